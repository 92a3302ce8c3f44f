"""hil/linear."""
