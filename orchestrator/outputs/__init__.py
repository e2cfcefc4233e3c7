"""What a run leaves behind: figures, the paper report, exports to other tools."""
