"""``python -m deepksoc.demo``: the command line lives in :mod:`deepksoc.cli.demo`; this module holds
nothing else, so running it imports no library module twice."""

if __name__ == "__main__":
    from deepksoc.cli.demo import main

    main()
