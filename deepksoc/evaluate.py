"""``python -m deepksoc.evaluate``: the command line lives in :mod:`deepksoc.cli.evaluate` (the
library is :mod:`deepksoc.evaluation`); this module holds nothing else, so running it imports no
library module twice."""

if __name__ == "__main__":
    from deepksoc.cli.evaluate import main

    main()
