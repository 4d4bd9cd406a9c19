"""``python -m deepksoc.search``: the command line lives in :mod:`deepksoc.cli.search`."""

if __name__ == "__main__":
    from deepksoc.cli.search import main

    main()
