# The teleoperation station: one image, one port (8000).
FROM python:3.11-slim

ENV PYTHONDONTWRITEBYTECODE=1 PYTHONUNBUFFERED=1 PIP_NO_CACHE_DIR=1 \
    NUMBA_CACHE_DIR=/srv/.numba-cache
WORKDIR /srv

COPY pyproject.toml README.md ./
COPY app ./app
COPY static ./static
RUN pip install . \
    && useradd --create-home station \
    && chown -R station /srv
USER station

# Compile the numba kernels at build time so the first solve does not pay for it.
RUN python -c "from app import ik; ik.warm_up()"

EXPOSE 8000
HEALTHCHECK --interval=10s --timeout=3s --retries=3 \
    CMD python -c "import urllib.request; urllib.request.urlopen('http://127.0.0.1:8000/healthz')"
# The operator token comes from DPSO_OPERATOR_TOKEN (compose passes it through).
CMD ["python", "-m", "app", "serve", "--host", "0.0.0.0", "--port", "8000"]
