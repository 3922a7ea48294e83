# Set-up and tests on a fresh machine with Python 3.11+:
#   make demo       - create .venv, install trike, run the paper's experiment
#   make test       - same set-up, then every test that runs natively (a few minutes)
#   make test-vcan  - the tests that need SocketCAN vcan0 (here: in a QEMU VM, slow)
#   .ci/run         - both, as CI runs them (a skip is a failure there)
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed
# the whole VM batch (boot + every vcan test under software emulation)
TRIKE_VCAN_VM_TIMEOUT ?= 5400
export TRIKE_VCAN_VM_TIMEOUT

.PHONY: demo test test-vcan bench clean

$(STAMP): pyproject.toml
	$(PYTHON) -c 'import sys; sys.exit(0 if sys.version_info >= (3, 11) else "trike needs Python >= 3.11")'
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install -q --disable-pip-version-check -e '.[test]'
	touch $(STAMP)

demo: $(STAMP)
	$(BIN)/trike demo

test: $(STAMP)
	@echo "make test: every test that runs natively. Left out: the tests marked vcan (they need"
	@echo "  SocketCAN vcan0; 'make test-vcan' runs them, in a QEMU VM where the kernel has no vcan)."
	@$(BIN)/python -m pytest -m "not vcan" $(PYTEST_ARGS) || { rc=$$?; [ $$rc -ne 5 ] || echo "make test: pytest collected no tests" >&2; exit $$rc; }

test-vcan: $(STAMP)
	@echo "make test-vcan: the tests marked vcan. With vcan0 here they run directly; otherwise in ONE"
	@echo "  QEMU VM boot (software emulation, 20-40x slower: about 30-50 min on 2 busy cores)."
	@echo "  As root it first installs what is missing: apt-get install qemu-system-x86 busybox-static"
	@echo "  can-utils, and downloads Debian's linux-image-amd64 (~70 MB, unpacked, not installed) to"
	@echo "  ~/.cache/trike-vcan-vm. Progress: one line per step and per test, live from the VM."
	@$(BIN)/python -m pytest -v -m vcan $(PYTEST_ARGS) || { rc=$$?; [ $$rc -ne 5 ] || echo "make test-vcan: pytest collected no tests" >&2; exit $$rc; }

bench: $(STAMP)
	for b in benchmarks/*.py; do $(BIN)/python $$b || exit 1; done

clean:
	rm -rf $(VENV) out build *.egg-info
