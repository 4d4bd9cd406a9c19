"""``python -m deepksoc.train``: the command line lives in :mod:`deepksoc.cli.train`; this module holds
nothing else, so running it imports no library module twice."""

if __name__ == "__main__":
    from deepksoc.cli.train import main

    main()
