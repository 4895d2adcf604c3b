# The two set-up commands of the README: `make demo` and `make test`. Both install first (idempotent).
VENV ?= .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.dlrobo-installed

.PHONY: install demo test lint clean

install: $(STAMP)
	@bash scripts/install-system.sh

$(STAMP): pyproject.toml scripts/install-python.sh
	@bash scripts/install-python.sh $(VENV)
	@touch $(STAMP)

demo: install
	@bash examples/demo.sh

test: lint
	$(PY) -m pytest -q

lint: install
	$(VENV)/bin/ruff check .
	$(VENV)/bin/ruff format --check .

clean:
	rm -rf $(VENV) build *.egg-info
