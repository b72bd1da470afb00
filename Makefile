# sitecap: the two commands a new user needs are `make demo` and `make test`.
# Both run the idempotent set-up step first (Debian packages, Python venv, ONNX Runtime).

CARGO ?= cargo
export CARGO_TERM_COLOR ?= never

.PHONY: setup build test lint demo bench clean

setup:
	@bash scripts/setup.sh

build: setup
	$(CARGO) build --release --locked

# SITECAP_STRICT=1 turns "skipped: not set up" into failures for everything the set-up step
# provides (ONNX Runtime, the Python readers). Tests that need ../shared (real third-party
# data) are #[ignore = "needs ../shared/..."]: where ../shared is beside the checkout they
# run (--include-ignored), so nothing skips in CI; where it is absent cargo's summary lines
# count them as ignored.
test: setup
	SITECAP_STRICT=1 $(CARGO) test --release --locked --workspace$(if $(wildcard ../shared), -- --include-ignored)

lint:
	$(CARGO) fmt --all -- --check
	$(CARGO) clippy --release --locked --workspace --all-targets -- -D warnings

demo: build
	@bash scripts/demo.sh

# bench/metrics is left out: its pycocotools peer takes about 15 minutes here.
bench: build
	@python3 bench/ingest
	@python3 bench/simulate
	@python3 bench/replay
	@python3 bench/accuracy

clean:
	$(CARGO) clean
