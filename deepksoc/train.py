"""``python -m deepksoc.train``: see :mod:`deepksoc.cli.train`."""

if __name__ == "__main__":  # pragma: no cover - exercised through the CLI tests
    from deepksoc.cli.train import main

    main()
