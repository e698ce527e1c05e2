# AcousticFusion runtime image: af-server, af-agent, af-sim and af-eval (prebuilt by `cargo build --release`,
# copied from the build context's bin/ folder; docker/fleet.sh prepares it) on Debian bookworm.
#   BASE: acousticfusion/base:bookworm (docker/base-image.sh, no registry needed) or debian:bookworm-slim.
ARG BASE=acousticfusion/base:bookworm
FROM ${BASE}
# No-op on the debootstrapped base (the libraries are there); installs them on an official image.
RUN if ! ls /usr/lib/x86_64-linux-gnu/libopencv_features2d.so.406 >/dev/null 2>&1; then \
      apt-get update && apt-get install -y --no-install-recommends libopencv-core406 libopencv-imgproc406 \
        libopencv-features2d406 libopencv-calib3d406 ca-certificates curl && rm -rf /var/lib/apt/lists/*; \
    fi
COPY bin/ /usr/local/bin/
COPY configs/ /opt/acousticfusion/configs/
WORKDIR /opt/acousticfusion
