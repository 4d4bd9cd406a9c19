"""``python -m deepksoc.design``: the command line lives in :mod:`deepksoc.cli.design`; the
library package ``deepksoc.design`` is imported once, as itself."""

if __name__ == "__main__":
    from deepksoc.cli.design import main

    main()
