# The container image, built and run for real. Included by the Makefile (`include deploy/image.mk`, after
# deploy/ship.mk: it uses ship-venv).
#
#   make image                        the image from source (the Dockerfile as it is): docker/podman build
#                                     where one works and a registry answers, else buildah on local
#                                     stand-in bases (localhost/deft-standin/..., never pushed)
#   make image IMAGE_FROM=prebuilt    the same runtime stage on this commit's host build (target/release/deft,
#                                     .venv's onnxruntime): no second Rust build (CI)
#   make test-image                   the prebuilt image with buildah: its files, its ENTRYPOINT/CMD served as
#                                     its USER and checked over gRPC and /metrics, SIGTERM, its layers; a
#                                     broken Dockerfile and a wrong ENTRYPOINT shown to fail
#   make image-clean                  this script's images and containers, the stand-in cache
#
# buildah and debootstrap: `make ci-tools`. The stand-in bases' debootstrap tree is cached in IMAGE_CACHE
# (and the images in buildah's storage) between runs; a fresh machine starts without them.

IMAGE_FROM   ?= full
IMAGE_ENGINE ?= auto
IMAGE_BASES  ?= auto
IMAGE_CACHE  ?= /var/tmp/deft-image-cache
IMAGE_TAG    ?=

.PHONY: image test-image image-clean

# Prebuilt: the host's release binary (`release`: a no-op after CI's test-ship stage; scripts/image.py
# checks it newer than every input cargo recorded for it) and the venv's onnxruntime.
image: $(if $(filter prebuilt,$(IMAGE_FROM)),release venv)
	$(PYTHON) scripts/image.py build --from $(IMAGE_FROM) --engine $(IMAGE_ENGINE) --bases $(IMAGE_BASES) \
		--cache $(IMAGE_CACHE) $(if $(IMAGE_TAG),--tag $(IMAGE_TAG))

test-image: release ship-venv
	$(PY) scripts/image_check.py --bases $(IMAGE_BASES) --cache $(IMAGE_CACHE)

image-clean:
	$(PYTHON) scripts/image.py clean --cache $(IMAGE_CACHE)
