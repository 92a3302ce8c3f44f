"""hil/model."""
