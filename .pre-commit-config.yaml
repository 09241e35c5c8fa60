# What `make lint` runs, before each commit (`pip install pre-commit && pre-commit install`). Local hooks:
# they run the project's own pinned tools from .venv (`make venv`), so nothing is downloaded and the
# versions are the lock file's. tests/test_architecture.py checks that these are the Makefile's commands.
repos:
  - repo: local
    hooks:
      - id: ruff-check
        name: ruff check
        entry: .venv/bin/ruff check
        language: system
        types_or: [python, pyi]
      - id: ruff-format
        name: ruff format --check
        entry: .venv/bin/ruff format --check
        language: system
        types_or: [python, pyi]
      - id: mypy
        name: mypy
        entry: .venv/bin/mypy
        language: system
        pass_filenames: false
        types_or: [python, pyi]
