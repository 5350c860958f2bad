# footlab: the REST API, the landing page and the live lab on one port.
#   docker build -t footlab . && docker run -p 8000:8000 footlab
FROM python:3.11-slim

RUN useradd --create-home --uid 10001 footlab
WORKDIR /app
COPY pyproject.toml README.md __init__.py ./
COPY sim ./sim
COPY server ./server
COPY static ./static
COPY reproduce ./reproduce
# the README's install command (tests/test_packaging.py checks they agree)
RUN pip install --no-cache-dir .

USER footlab
# The designer's compiled kernels (numba), built now for every foot count so that a
# container starts without compiling: cached where the footlab user can write (site-packages is
# root's), and for a generic x86-64 CPU, so the cache is valid on whatever machine runs
# the image (numba keys it by CPU; the kernels measured no slower compiled this way).
ENV NUMBA_CACHE_DIR=/home/footlab/.cache/numba NUMBA_CPU_NAME=generic
RUN python -c "from footlab.sim.design import MAX_FEET, prepare; prepare(range(1, MAX_FEET + 1))"
EXPOSE 8000
HEALTHCHECK --interval=30s --timeout=5s --start-period=20s --retries=3 \
  CMD python -c "import sys, urllib.request; sys.exit(urllib.request.urlopen('http://127.0.0.1:8000/healthz', timeout=4).status != 200)"
CMD ["footlab", "serve", "--host", "0.0.0.0", "--port", "8000"]
