"""``python -m deepksoc.fit``: see :mod:`deepksoc.cli.fit`."""

if __name__ == "__main__":  # pragma: no cover - exercised through the CLI tests
    from deepksoc.cli.fit import main

    main()
