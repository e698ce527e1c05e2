# AcousticFusion runtime image: af-server and af-agent (prebuilt release binaries, stripped, copied from the
# build context's bin/ folder, which docker/compose.sh prepares; see docker/lib.sh build_image) and only the
# shared libraries they load, on an empty root. No shell, no package manager, no HTTP client: the server's
# healthcheck is `af-server health`. Containers run as the unprivileged uid/gid 65534.
#   BASE: where the libraries come from: acousticfusion/base:bookworm (docker/base-image.sh, no registry
#   needed) or debian:bookworm-slim (from a registry; the libraries are then installed here first).
ARG BASE=acousticfusion/base:bookworm
FROM ${BASE} AS libs
# No-op on the debootstrapped base (the libraries are there); installs them on an official image.
RUN if ! ls /usr/lib/x86_64-linux-gnu/libopencv_features2d.so.406 >/dev/null 2>&1; then \
      apt-get update && apt-get install -y --no-install-recommends libopencv-core406 libopencv-imgproc406 \
        libopencv-features2d406 libopencv-calib3d406 && rm -rf /var/lib/apt/lists/*; \
    fi
COPY bin/ /rootfs/usr/local/bin/
# The binaries' shared-library closure as ldd resolves it (transitively, the dynamic loader included), each
# library copied under its canonical folder; /lib and /lib64 stay links into /usr as on Debian. The state
# folders (store, outbox) belong to the user the containers run as, so named volumes start writable.
RUN set -eu; \
    mkdir -p /rootfs/usr/lib /rootfs/usr/lib64 /rootfs/tmp /rootfs/etc /state/af /state/af-agent; \
    for d in lib lib64; do if [ -L /$d ]; then ln -s usr/$d /rootfs/$d; fi; done; \
    for b in /rootfs/usr/local/bin/*; do \
      ldd "$b" | grep -q 'not found' && { ldd "$b"; exit 1; }; \
      ldd "$b" | awk '$2 == "=>" && $3 ~ /^\// { print $3 } $1 ~ /^\// { print $1 }'; \
    done | sort -u | while read -r lib; do \
      dest=/rootfs$(readlink -f "$(dirname "$lib")")/$(basename "$lib"); \
      mkdir -p "$(dirname "$dest")"; cp -L "$lib" "$dest"; \
    done; \
    chmod 1777 /rootfs/tmp; \
    echo 'nobody:x:65534:65534:nobody:/nonexistent:/usr/sbin/nologin' > /rootfs/etc/passwd; \
    echo 'nogroup:x:65534:' > /rootfs/etc/group

FROM scratch
COPY --from=libs /rootfs/ /
COPY --from=libs --chown=65534:65534 /state/ /var/lib/
COPY configs/ /opt/acousticfusion/configs/
ENV PATH=/usr/local/bin
WORKDIR /opt/acousticfusion
USER 65534:65534
