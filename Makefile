# AcousticFusion: the two commands of the README.
#   make demo   the main job (see README "What `make demo` shows")
#   make test   every test of the workspace
# Both install the system packages they need (Debian/Ubuntu, idempotent) and build what they need.

SHELL := /bin/bash
.SHELLFLAGS := -euo pipefail -c

# Real data (never committed) is read from AF_DATA; the default is shared/data beside the repository.
AF_DATA ?= $(abspath $(CURDIR)/../shared/data)
export AF_DATA
CARGO ?= cargo
# Where the demo writes its generated datasets and results.
OUT ?= $(CURDIR)/out

SYSTEM_PACKAGES := pkg-config clang libclang-dev libopencv-dev
TEST_PACKAGES := chromium

.PHONY: deps test-deps demo test

# Installs the Debian packages in $(1) that are missing (idempotent; sudo when not root).
define ensure_packages
	@missing=""; for p in $(1); do dpkg-query -W -f='$${Status}' $$p 2>/dev/null | grep -q "install ok installed" || missing="$$missing $$p"; done; \
	if [ -n "$$missing" ]; then \
	  echo "installing system packages:$$missing"; \
	  sudo=""; [ "$$(id -u)" -eq 0 ] || sudo=sudo; \
	  $$sudo apt-get update -qq && DEBIAN_FRONTEND=noninteractive $$sudo apt-get install -y -qq $$missing; \
	fi
endef

deps:
	@command -v $(CARGO) >/dev/null || { echo "error: cargo not found; install Rust >= 1.89 (https://rustup.rs) first" >&2; exit 1; }
	$(call ensure_packages,$(SYSTEM_PACKAGES))

# Headless Chromium for the viewer test.
test-deps:
	$(call ensure_packages,$(TEST_PACKAGES))

demo: deps
	$(CARGO) build --release --workspace --bins
	OUT="$(OUT)" bash docker/fleet.sh

# The binaries first: the end-to-end tests run af-sim, af-agent and af-server as separate processes.
test: deps test-deps
	$(CARGO) build --release --workspace --bins
	$(CARGO) test --workspace --release
