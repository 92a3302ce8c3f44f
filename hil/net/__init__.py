"""hil/net."""
