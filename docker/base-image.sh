#!/usr/bin/env bash
# Builds the Debian base image the Dockerfile takes the runtime libraries from, without a registry: debootstrap a
# bookworm root with the libraries af-agent and af-server link against, and `docker import` it. The runtime image
# keeps only the files those binaries load (docker/Dockerfile), so this image's size does not reach it.
#   docker/base-image.sh [IMAGE]        (default acousticfusion/base:bookworm)
# Where a registry is reachable, pass an official image instead: --build-arg BASE=debian:bookworm-slim
# (the Dockerfile then installs the same libraries itself).
set -euo pipefail
image=${1:-acousticfusion/base:bookworm}
mirror=${DEBIAN_MIRROR:-http://deb.debian.org/debian}
if docker image inspect "$image" >/dev/null 2>&1; then
  echo "base image $image already present"
  exit 0
fi
sudo=""; [ "$(id -u)" -eq 0 ] || sudo=sudo
command -v debootstrap >/dev/null || $sudo apt-get install -y -qq debootstrap
root=$(mktemp -d /var/tmp/af-rootfs.XXXXXX)
trap '$sudo rm -rf "$root"' EXIT
libs=libopencv-core406,libopencv-imgproc406,libopencv-features2d406,libopencv-calib3d406,libopencv-flann406
echo "debootstrapping bookworm into $root (a few minutes)"
$sudo debootstrap --variant=minbase --include="$libs" bookworm "$root" "$mirror" >/dev/null
$sudo chroot "$root" apt-get clean
$sudo rm -rf "$root"/var/lib/apt/lists/* "$root"/usr/share/doc/* "$root"/usr/share/man/*
$sudo tar -C "$root" -c . | docker import - "$image" >/dev/null
echo "imported $image"
