# Container tree, Python client and deployment checks. Included by the Makefile (`include deploy/ship.mk`,
# after PY, VENV and STAMP are defined).
#
#   make runtime-tree   the container image's file tree in target/runtime-tree (one release build)
#   make serve-tree     start the service from it with only the image's environment (tiny model)
#   make test-ship      manifests, runtime tree, observability files, Python client against the tree
#                       (the client installed from clients/python: pip install ./clients/python)
#   make ci-tools       Debian's prometheus package (promtool + a real Prometheus for the tests),
#                       chromium (the headless-browser check of the 3D view) and redis-server (the
#                       shared scene store's tests, tests/service/shared_scenes.rs), buildah and
#                       debootstrap (the container image, deploy/image.mk); optional

SHIP_REQ   := clients/python/requirements.txt deploy/requirements.txt
SHIP_STAMP := $(VENV)/.ship-installed
# The Python client, installed as a package (not editable) from its folder: the build generates the
# deft.v1 stubs from the proto (clients/python/setup.py, grpcio-tools in pip's isolated build
# environment), so it is reinstalled whenever the proto or the client's sources change. The client
# tests, cell_controller.py and the README commands import this installed package.
CLIENT_DIR   := clients/python
CLIENT_SRC   := proto/deft/v1/planner.proto $(CLIENT_DIR)/pyproject.toml $(CLIENT_DIR)/setup.py \
                $(CLIENT_DIR)/README.md $(wildcard $(CLIENT_DIR)/src/deft_client/*.py)
CLIENT_STAMP := $(VENV)/.client-installed
TREE       ?= target/runtime-tree
TREE_MODEL ?= tests/fixtures/tiny-denoiser.json

.PHONY: ship-venv release runtime-tree serve-tree test-ship validate-deploy ci-tools

$(SHIP_STAMP): $(STAMP) $(SHIP_REQ)
	$(PIP) $(addprefix -r ,$(SHIP_REQ))
	touch $@

# setuptools builds in place, in $(CLIENT_DIR)/build: removed first, so that no file of an earlier
# build (a module since deleted) gets into the wheel.
$(CLIENT_STAMP): $(SHIP_STAMP) $(CLIENT_SRC)
	rm -rf $(CLIENT_DIR)/build
	$(PIP) ./$(CLIENT_DIR)
	touch $@

ship-venv: $(SHIP_STAMP) $(CLIENT_STAMP)

release:
	cargo build --release --locked

runtime-tree: release ship-venv
	$(PY) scripts/runtime_tree.py build $(TREE) --model $(TREE_MODEL)

serve-tree: runtime-tree
	$(PY) scripts/runtime_tree.py run $(TREE) -e DEFT_LISTEN=127.0.0.1:50051 -e DEFT_METRICS_LISTEN=127.0.0.1:9090

validate-deploy: ship-venv
	$(PY) deploy/validate.py

test-ship: runtime-tree validate-deploy
	cd deploy && DEFT_RUNTIME_TREE=$(abspath $(TREE)) $(abspath $(PY)) -m pytest -q tests
	cd clients/python && DEFT_RUNTIME_TREE=$(abspath $(TREE)) $(abspath $(PY)) -m pytest -q tests

# promtool and prometheus from Debian (the tests skip those checks without them), chromium (the
# headless-browser check of the 3D view, clients/python/tests/test_view.py, skips without it) and
# redis-server 7 (the shared scene store's tests start their own; they skip loudly without it, fail
# under DEFT_REQUIRE_REDIS=1 as in CI), buildah and debootstrap (`make image` / `make test-image`
# without a container engine: deploy/image.mk): one apt-get update, one install each; an install that
# fails is reported, not fatal. policy-rc.d keeps the packages from starting their daemons.
ci-tools:
	@want=; if command -v prometheus >/dev/null && command -v promtool >/dev/null; then echo "prometheus: $$(command -v prometheus)"; else want=prometheus; fi; \
	  if command -v chromium >/dev/null; then echo "chromium: $$(command -v chromium)"; else want="$$want chromium"; fi; \
	  if command -v redis-server >/dev/null; then echo "redis-server: $$(command -v redis-server)"; else want="$$want redis-server"; fi; \
	  if command -v buildah >/dev/null; then echo "buildah: $$(command -v buildah)"; else want="$$want buildah"; fi; \
	  if command -v debootstrap >/dev/null; then echo "debootstrap: $$(command -v debootstrap)"; else want="$$want debootstrap"; fi; \
	  if [ -n "$$want" ]; then \
	  created=; if [ ! -e /usr/sbin/policy-rc.d ]; then printf '#!/bin/sh\nexit 101\n' > /usr/sbin/policy-rc.d; chmod +x /usr/sbin/policy-rc.d; created=1; fi; \
	  apt-get update -qq || echo "WARNING: apt-get update failed"; \
	  for p in $$want; do \
	    DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends $$p \
	      || echo "WARNING: could not install Debian's $$p: the checks that need it will be skipped"; \
	  done; \
	  if [ -n "$$created" ]; then rm -f /usr/sbin/policy-rc.d; fi; fi
