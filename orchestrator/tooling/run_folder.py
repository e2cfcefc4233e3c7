"""Run folders that are never mixed: a run writes into a staging folder and moves it into place.

:func:`check_target` refuses, before anything is built or written, an output path that
cannot become a run folder (empty, under a file, a file itself, an existing non-empty
folder without ``overwrite``). :class:`RunFolder` then creates a hidden staging folder next
to the target; :meth:`RunFolder.publish` moves it into place at the end of the run (or at
its failure), replacing an old folder only then; :meth:`RunFolder.discard` removes it
after a bad input, so an input error leaves nothing behind and an existing run folder is
never touched before the new run has produced its own.
"""

from __future__ import annotations

import os
import shutil
import tempfile
from pathlib import Path


class RunFolderError(ValueError):
    """The output path cannot hold a run; ``str(err)`` names the flag, the path and the fix."""


def nearest_folder(path: Path, flag: str) -> Path:
    """The nearest existing ancestor of ``path`` (or ``path`` itself); refused if it is a file."""
    existing = next(p for p in [path.absolute(), *path.absolute().parents] if p.exists())
    if not existing.is_dir() and existing != path.absolute():
        raise RunFolderError(f"{flag}: {path} is under {existing}, which is a file; give a path elsewhere")
    return existing


def check_folder(folder: str | Path, flag: str = "--out", create: bool = False) -> Path:
    """``folder`` as a Path if a folder can be written there, else :class:`RunFolderError`.

    Refuses an empty path, a file, a path under a file and a place where nothing can be
    created (tried with a probe folder, removed again). With ``create`` the folder is made.
    """
    if str(folder).strip() == "":
        raise RunFolderError(f"{flag}: the path is empty; give a folder, e.g. {flag} runs/my_run")
    folder = Path(folder)
    if folder.exists() and not folder.is_dir():
        raise RunFolderError(f"{flag}: {folder} is a file; give a folder (or remove the file)")
    existing = nearest_folder(folder, flag)
    try:
        os.rmdir(tempfile.mkdtemp(dir=existing, prefix=".auh-probe-"))
        if create:
            folder.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise RunFolderError(f"{flag}: cannot write in {existing}: {err.strerror}; give a writable folder") from None
    return folder


def check_target(target: str | Path, overwrite: bool = False, flag: str = "--out", what: str = "run") -> Path:
    """The run folder ``target`` as a Path, or :class:`RunFolderError` if it cannot be one.

    Parameters
    ----------
    target : str or Path
        The folder the run will be in.
    overwrite : bool
        Allow replacing an existing non-empty folder (at the end of the new run).
    flag : str
        The command-line flag or API argument named in error messages.
    what : str
        What will fill the folder ("run", "export"), named in error messages.
    """
    target = check_folder(target, flag)
    if target.is_dir() and any(target.iterdir()) and not overwrite:
        raise RunFolderError(f"{flag}: {target} already holds files; give a new folder, or add "
                             f"--overwrite to replace it when the new {what} has finished")
    return target


def fresh_path(path: str | Path) -> Path:
    """``path``, or ``path-2``, ``path-3``, ... if it exists (default run folders of one second)."""
    path, n = Path(path), 2
    candidate = path
    while candidate.exists():
        candidate = path.with_name(f"{path.name}-{n}")
        n += 1
    return candidate


class RunFolder:
    """A run's output folder, written in a staging folder beside ``target`` and moved into place.

    Parameters
    ----------
    target : Path
        The final run folder (checked with :func:`check_target`).
    overwrite : bool
        Replace an existing non-empty ``target`` at :meth:`publish`.
    flag : str
        Named in error messages.
    """

    def __init__(self, target: str | Path, overwrite: bool = False, flag: str = "--out"):
        self.target = check_target(target, overwrite, flag)
        self.flag = flag
        self.staging: Path | None = None

    def create(self) -> Path:
        """Make the staging folder (hidden, beside the target) and return it."""
        parent = self.target.absolute().parent
        try:
            parent.mkdir(parents=True, exist_ok=True)
            self.staging = Path(tempfile.mkdtemp(dir=parent, prefix=f".{self.target.name}.staging-"))
        except OSError as err:
            raise RunFolderError(f"{self.flag}: cannot create a folder in {parent}: {err.strerror}; "
                                 "give a writable folder") from None
        os.chmod(self.staging, 0o755)  # mkdtemp makes it private; a run folder is an ordinary folder
        return self.staging

    def publish(self) -> Path:
        """Move the staging folder to the target (replacing an old one only now); returns the target."""
        if self.staging is None:
            raise RuntimeError("RunFolder.publish before create")
        old = None
        if self.target.is_dir():
            old = Path(tempfile.mkdtemp(dir=self.target.absolute().parent, prefix=f".{self.target.name}.old-"))
            os.rmdir(old)
            os.rename(self.target, old)
        os.rename(self.staging, self.target)
        self.staging = None
        if old is not None:
            shutil.rmtree(old, ignore_errors=True)
        return self.target

    def discard(self) -> None:
        """Remove the staging folder (after a bad input: nothing of the run is kept)."""
        if self.staging is not None:
            shutil.rmtree(self.staging, ignore_errors=True)
            self.staging = None
