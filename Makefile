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

SYSTEM_PACKAGES := pkg-config clang libclang-dev libopencv-dev

.PHONY: deps demo test

deps:
	@command -v $(CARGO) >/dev/null || { echo "error: cargo not found; install Rust >= 1.89 (https://rustup.rs) first" >&2; exit 1; }
	@missing=""; for p in $(SYSTEM_PACKAGES); do dpkg-query -W -f='$${Status}' $$p 2>/dev/null | grep -q "install ok installed" || missing="$$missing $$p"; done; \
	if [ -n "$$missing" ]; then \
	  echo "installing system packages:$$missing"; \
	  sudo=""; [ "$$(id -u)" -eq 0 ] || sudo=sudo; \
	  $$sudo apt-get update -qq && DEBIAN_FRONTEND=noninteractive $$sudo apt-get install -y -qq $$missing; \
	fi

demo: deps
	$(CARGO) build --release --workspace --bins
	bash docker/demo.sh

test: deps
	$(CARGO) test --workspace --release
