"""``python -m sdff.cli``: the ``sdff`` command."""

from sdff.cli.commands import main

if __name__ == "__main__":
    main()
