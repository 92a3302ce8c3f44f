"""``python -m sdff.cli``: the ``sdff`` command."""

from sdff.cli.main import main

if __name__ == "__main__":
    main()
