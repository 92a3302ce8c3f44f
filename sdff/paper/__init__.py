"""sdff/paper."""
