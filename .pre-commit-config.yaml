# pre-commit hooks (https://pre-commit.com): `pre-commit install` once, then every commit is
# linted and formatted by ruff, the same version as constraints.txt pins and CI runs.
repos:
  - repo: https://github.com/astral-sh/ruff-pre-commit
    rev: v0.17.7
    hooks:
      - id: ruff-check
      - id: ruff-format
