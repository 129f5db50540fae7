# The two commands of the README:
#   make demo   set up, then run the built-in default scene into out/default (untracked)
#   make test   set up, then run the test suite
.PHONY: setup demo test bench reproduce clean
PRIMO = .venv/bin/primo

setup:
	@bash scripts/setup.sh

demo: setup
	$(PRIMO) run scenes/default.toml --out out/default

test: setup
	.venv/bin/python -m pytest -q

bench: setup
	$(PRIMO) bench

reproduce: setup
	$(PRIMO) reproduce all

clean:
	rm -rf .venv build *.egg-info .pytest_cache
