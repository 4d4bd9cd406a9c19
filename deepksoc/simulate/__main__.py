"""``python -m deepksoc.simulate``: the command line lives in :mod:`deepksoc.cli.simulate`; the
library package ``deepksoc.simulate`` is imported once, as itself."""

if __name__ == "__main__":
    from deepksoc.cli.simulate import main

    main()
