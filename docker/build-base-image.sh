#!/bin/sh
# Build a local base image for the Dockerfile from Debian packages, for machines that cannot pull
# python:3.11-slim from Docker Hub (project issue 14). Run as root (debootstrap needs it):
#
#   docker/build-base-image.sh [IMAGE_NAME]        # default vfa-base:bookworm
#   VFA_BASE_IMAGE=vfa-base:bookworm docker-compose -f docker-compose.yml -f docker-compose.offline.yml build
#
# The image is Debian bookworm's minimal variant with python3, python3-venv and ca-certificates
# (Python 3.11, as python:3.11-slim), imported with `docker import`. Environment:
#   VFA_DEBIAN_MIRROR   the Debian mirror (default http://deb.debian.org/debian)
#   VFA_DEBIAN_SUITE    the release (default bookworm)
set -eu

image=${1:-vfa-base:bookworm}
mirror=${VFA_DEBIAN_MIRROR:-http://deb.debian.org/debian}
suite=${VFA_DEBIAN_SUITE:-bookworm}

for tool in debootstrap docker tar; do
    command -v "$tool" >/dev/null 2>&1 || { echo "build-base-image: $tool not found (apt-get install debootstrap docker.io)" >&2; exit 2; }
done
if [ "$(id -u)" -ne 0 ]; then
    echo "build-base-image: debootstrap needs root" >&2
    exit 2
fi

rootfs=$(mktemp -d "${TMPDIR:-/tmp}/vfa-base-rootfs.XXXXXX")
trap 'rm -rf "$rootfs"' EXIT INT TERM

echo "build-base-image: debootstrap $suite from $mirror into $rootfs" >&2
debootstrap --variant=minbase --include=python3,python3-venv,ca-certificates "$suite" "$rootfs" "$mirror" >&2
# package lists and downloaded archives are not needed at run time
rm -rf "$rootfs"/var/lib/apt/lists/* "$rootfs"/var/cache/apt/archives/*.deb "$rootfs"/var/cache/apt/*.bin

echo "build-base-image: importing as $image" >&2
tar --numeric-owner -C "$rootfs" -c . | docker import \
    --change 'ENV PATH=/usr/local/sbin:/usr/local/bin:/usr/sbin:/usr/bin:/sbin:/bin' \
    --change 'ENV LANG=C.UTF-8' \
    --change 'CMD ["python3"]' \
    --message "debootstrap --variant=minbase $suite (python3, python3-venv, ca-certificates)" \
    - "$image" >/dev/null
docker run --rm "$image" python3 -c 'import sys, venv, ssl; print("build-base-image:", "'"$image"'", "Python", sys.version.split()[0])'
