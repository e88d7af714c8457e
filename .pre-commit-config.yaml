# The checks CI runs first, before each commit: `pre-commit install` once (pip install pre-commit).
repos:
  - repo: local
    hooks:
      - id: ruff
        name: ruff check
        entry: ruff check
        language: system
        types: [python]
      - id: ruff-format
        name: ruff format
        entry: ruff format --check
        language: system
        types: [python]
      - id: mypy
        name: mypy (strict on core)
        entry: mypy
        language: system
        pass_filenames: false
        types: [python]
