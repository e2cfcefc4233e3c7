"""Building the FMUs, their documentation pages, and hosts outside Python."""
