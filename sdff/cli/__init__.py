"""sdff/cli."""
