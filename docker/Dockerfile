# The teleoperation station as an installed wheel: built in one stage, installed in the next,
# run from a directory that holds no source (so it serves what the wheel ships, static/ included).

FROM python:3.11-slim AS build
WORKDIR /src
COPY pyproject.toml README.md ./
COPY app ./app
COPY static ./static
RUN pip wheel --no-deps --wheel-dir /dist .

FROM python:3.11-slim
ENV PYTHONDONTWRITEBYTECODE=1 PYTHONUNBUFFERED=1 PIP_NO_CACHE_DIR=1 \
    NUMBA_CACHE_DIR=/var/cache/dpso-numba \
    DPSO_HOST=0.0.0.0 DPSO_PORT=8000 DPSO_STATE_DIR=/var/lib/dpso
COPY --from=build /dist /dist
RUN pip install /dist/*.whl && rm -rf /dist \
    && useradd --create-home station \
    && mkdir -p /var/lib/dpso /var/cache/dpso-numba && chown station /var/lib/dpso /var/cache/dpso-numba
USER station
WORKDIR /home/station

# Compile the numba kernels at build time so the first solve does not pay for it.
RUN python -c "from app import ik; ik.warm_up()"

EXPOSE 8000
# The safety state and the recordings (bounded: DPSO_RECORDING__MAX_BYTES, __MAX_AGE_DAYS).
VOLUME /var/lib/dpso
HEALTHCHECK --interval=10s --timeout=3s --start-period=30s --retries=3 \
    CMD python -c "import urllib.request; urllib.request.urlopen('http://127.0.0.1:8000/healthz')"
# Settings come from DPSO_ variables (compose passes DPSO_OPERATOR_TOKEN through) or a TOML
# file mounted and given with --config; `serve --api-only` makes a stateless REST replica.
ENTRYPOINT ["dpso-teleop"]
CMD ["serve"]
