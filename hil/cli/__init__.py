"""hil/cli."""
