"""``python -m deepksoc.fit``: the command line lives in :mod:`deepksoc.cli.fit`; this module holds
nothing else, so running it imports no library module twice."""

if __name__ == "__main__":
    from deepksoc.cli.fit import main

    main()
