# voxcast server image on Debian 12. Build from the repository root:
#   docker build -f deploy/Dockerfile -t voxcast .
# Run (TLS and tokens from a mounted secret; the store on a volume):
#   docker run -v voxcast-store:/var/lib/voxcast -v /etc/voxcast:/etc/voxcast:ro -p 50051:50051 voxcast \
#     --tls-cert /etc/voxcast/tls.crt --tls-key /etc/voxcast/tls.key --auth-tokens /etc/voxcast/tokens
FROM debian:12 AS build
WORKDIR /src
COPY deploy/install-deps.sh deploy/install-deps.sh
RUN ./deploy/install-deps.sh
COPY . .
RUN cmake --preset release -DVOXCAST_BUILD_TESTS=OFF && cmake --build build --target voxcast-server voxcast \
      voxcast_gl_egl voxcast_gl_osmesa

FROM debian:12
# Runtime libraries only: the build stage's -dev packages pull them in there; here the
# same list is installed and the headers are harmless, which keeps one list to maintain.
COPY deploy/install-deps.sh /tmp/install-deps.sh
RUN /tmp/install-deps.sh && rm -rf /var/lib/apt/lists/* /tmp/install-deps.sh \
    && useradd --system --uid 10001 --home-dir /var/lib/voxcast --create-home voxcast
COPY --from=build /src/build/voxcast-server /src/build/voxcast /usr/local/bin/
COPY --from=build /src/build/libvoxcast_gl_egl.so /src/build/libvoxcast_gl_osmesa.so /usr/local/bin/
USER 10001
VOLUME /var/lib/voxcast
EXPOSE 50051 9464
# Inside the container the server must listen beyond loopback; protect it with TLS and
# tokens (the arguments above), or keep the port unpublished.
ENTRYPOINT ["/usr/local/bin/voxcast-server", "serve", "--listen", "0.0.0.0:50051", "--store", "/var/lib/voxcast"]
