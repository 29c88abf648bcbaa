# The two fresh-machine commands (README): `make render` and `make test`.
# Both install what they need first (scripts/bootstrap.sh: libLLVM, .venv, pinned packages)
# and are safe to run again: bootstrap skips what is done, render resumes or says it is complete.
N ?= 500
ARGS ?=

.PHONY: render test bench setup
setup:
	@bash scripts/bootstrap.sh

render: setup
	.venv/bin/endosim render --n $(N) $(ARGS)

# ruff first (pyproject.toml: line length, pyflakes, import order, function size): seconds
test: setup
	.venv/bin/ruff check .
	.venv/bin/python -m pytest -q $(ARGS)

bench: setup
	.venv/bin/python benchmarks/render_speed.py $(ARGS)
