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
# provides (ONNX Runtime, the Python readers); tests that need ../shared/data still skip
# with a printed reason when it is absent.
test: setup
	SITECAP_STRICT=1 $(CARGO) test --release --locked --workspace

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
