"""hil/campaign."""
