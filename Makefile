# Developer entry points (see README.md): make lint | test | test-fast | bench
# test-fast: the unit and integration tiers without their slow runs (tests/learning is slow)
.PHONY: lint test test-fast bench docs

lint:
	ruff check .
	mypy
	lint-imports

test:
	pytest

test-fast:
	pytest -m "not slow"

bench:
	python scripts/bench_cartpole.py --seeds 5

docs:
	mkdocs build --strict
