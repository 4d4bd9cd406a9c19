"""``python -m deepksoc.benchmark``: the command line lives in :mod:`deepksoc.cli.benchmark`."""

if __name__ == "__main__":
    from deepksoc.cli.benchmark import main

    main()
