# voxcast server image on Debian 12. Build from the repository root:
#   docker build -f deploy/Dockerfile -t voxcast .
# Run with TLS and tokens from a mounted secret (files owned by uid 10001, tokens mode 0600)
# and the store on a volume:
#   docker run -v voxcast-store:/var/lib/voxcast -v /etc/voxcast:/run/secrets/voxcast:ro \
#     -p 50051:50051 -p 9464:9464 voxcast
# The secret directory holds tls.crt, tls.key and tokens (lines TOKEN ROLE STUDY-GLOB; a
# `metrics` token for Prometheus, which scrapes :9464/metrics with basic auth, the token as
# password). Without the tokens file the server refuses to start: it listens beyond
# loopback. Extra flags go after the image name (e.g. --pacs-allow pacs.example:8042).
FROM debian:12 AS build
WORKDIR /src
COPY deploy/install-deps.sh deploy/install-deps.sh
RUN ./deploy/install-deps.sh
COPY . .
RUN cmake --preset release -DVOXCAST_BUILD_TESTS=OFF && cmake --build build --target voxcast-server voxcast \
      voxcast_gl_egl voxcast_gl_osmesa

FROM debian:12 AS runtime
# Run-time libraries only (deploy/runtime-packages.txt): no compiler, no headers.
COPY deploy/runtime-packages.txt /tmp/runtime-packages.txt
RUN apt-get update -qq \
    && sed 's/#.*//' /tmp/runtime-packages.txt | xargs apt-get install -y -qq --no-install-recommends \
    && rm -rf /var/lib/apt/lists/* /tmp/runtime-packages.txt \
    && useradd --system --uid 10001 --home-dir /var/lib/voxcast --create-home voxcast
COPY --from=build /src/build/voxcast-server /src/build/voxcast /usr/local/bin/
COPY --from=build /src/build/libvoxcast_gl_egl.so /src/build/libvoxcast_gl_osmesa.so /usr/local/bin/
USER 10001
VOLUME /var/lib/voxcast
EXPOSE 50051 9464
# Beyond loopback, with TLS and tokens always: serve refuses a non-loopback --listen without
# --auth-tokens.
ENTRYPOINT ["/usr/local/bin/voxcast-server", "serve", "--listen", "0.0.0.0:50051", "--store", "/var/lib/voxcast", \
            "--tls-cert", "/run/secrets/voxcast/tls.crt", "--tls-key", "/run/secrets/voxcast/tls.key", \
            "--auth-tokens", "/run/secrets/voxcast/tokens", "--metrics-listen", "0.0.0.0:9464", "--log", "-"]
