# Developer entry points (see README.md): make lint | test | test-fast | bench
.PHONY: lint test test-fast bench

lint:
	ruff check .
	mypy

test:
	pytest

test-fast:
	pytest -m "not slow"

bench:
	python scripts/bench_cartpole.py --seeds 5
