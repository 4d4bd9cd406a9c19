"""``python -m deepksoc.evaluate``: the command line lives in :mod:`deepksoc.cli.evaluate`; the
library package ``deepksoc.evaluate`` is imported once, as itself."""

if __name__ == "__main__":
    from deepksoc.cli.evaluate import main

    main()
