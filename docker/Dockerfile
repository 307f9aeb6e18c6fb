# syntax=docker/dockerfile:1
# meshbake: one image for the API (`meshbake serve`) and the bake workers (`meshbake worker`).
# Build from the repository root:  docker build -f docker/Dockerfile -t meshbake .
# (docker/Dockerfile.dockerignore keeps the virtualenv, node_modules, caches and .git out of the context.)

# ---------------------------------------------------------------------------------------------- dashboard
# The web dashboard's front end (api/dashboard: TypeScript, bundled by esbuild) is built with npm here; only its
# dist/ reaches the image.
FROM node:22-bookworm-slim AS dashboard
WORKDIR /src/api/dashboard
COPY api/dashboard/package.json api/dashboard/package-lock.json ./
RUN npm ci --no-audit --no-fund
COPY api/dashboard/ ./
RUN npm run build

# ---------------------------------------------------------------------------------------------- build
# Dependencies and meshbake into a virtualenv. numba, numpy and OpenEXR come as manylinux wheels, which need glibc:
# hence Debian's slim Python, not Alpine's musl. No compiler is needed.
FROM python:3.11-slim-bookworm AS build
ENV PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1
RUN python -m venv /opt/venv
ENV PATH=/opt/venv/bin:$PATH
WORKDIR /src
COPY pyproject.toml README.md ./
COPY baker/ baker/
COPY service/ service/
COPY api/ api/
# The project's lower bounds are in pyproject.toml; the image installs what they resolve to at build time. The usd
# and fbx extras let the API take USD and FBX uploads (manylinux wheels, no system libraries).
# hadolint ignore=DL3013
RUN pip install --no-cache-dir ".[distributed,usd,fbx]"

# ---------------------------------------------------------------------------------------------- runtime
FROM python:3.11-slim-bookworm AS runtime
ENV PATH=/opt/venv/bin:$PATH \
    PYTHONUNBUFFERED=1 \
    PYTHONDONTWRITEBYTECODE=1 \
    NUMBA_CACHE_DIR=/var/cache/meshbake/numba \
    MESHBAKE_DATA=/var/lib/meshbake \
    MESHBAKE_HOST=0.0.0.0 \
    MESHBAKE_PORT=8000
RUN groupadd --system --gid 10001 meshbake \
    && useradd --system --uid 10001 --gid meshbake --home-dir /var/lib/meshbake --shell /usr/sbin/nologin meshbake \
    && mkdir -p /var/lib/meshbake /var/cache/meshbake/numba /srv/meshbake/shared \
    && chown -R meshbake:meshbake /var/lib/meshbake /var/cache/meshbake /srv/meshbake
COPY --from=build /opt/venv /opt/venv
COPY --from=dashboard /src/api/dashboard/dist /opt/venv/lib/python3.11/site-packages/api/dashboard/dist
USER 10001:10001
WORKDIR /var/lib/meshbake
# Compile every kernel now, into NUMBA_CACHE_DIR, so that a container's first bake pays no compile. The cache is
# keyed by the CPU: on a machine whose CPU differs from the build machine's, the kernels compile once more at the
# first start (the folder is writable), as they would without this step.
RUN python -c "from baker.pipeline import warm_up; warm_up()"
EXPOSE 8000
VOLUME ["/var/lib/meshbake"]
# One check for both commands: the API answers /healthz; a worker's supervisor keeps DATA/worker-health fresh.
HEALTHCHECK --interval=15s --timeout=5s --start-period=120s --retries=3 CMD ["python", "-m", "api.healthcheck"]
CMD ["meshbake", "serve", "--host", "0.0.0.0", "--port", "8000"]
