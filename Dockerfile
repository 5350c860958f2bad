# footlab: the REST API, landing page and (later) the live lab on one port.
#   docker build -t footlab . && docker run -p 8000:8000 footlab
FROM python:3.11-slim

RUN useradd --create-home --uid 10001 footlab
WORKDIR /app
COPY pyproject.toml README.md ./
COPY sim ./sim
COPY server ./server
COPY static ./static
# the README's install command (tests/test_packaging.py checks they agree)
RUN pip install --no-cache-dir .

USER footlab
# numba's cache of the designer's compiled kernels, built now so that a container starts
# in a second; a directory the footlab user can write (site-packages is root's)
ENV NUMBA_CACHE_DIR=/home/footlab/.cache/numba
RUN python -c "from sim.design import prepare; prepare()"
EXPOSE 8000
HEALTHCHECK --interval=30s --timeout=5s --start-period=20s --retries=3 \
  CMD python -c "import sys, urllib.request; sys.exit(urllib.request.urlopen('http://127.0.0.1:8000/healthz', timeout=4).status != 200)"
CMD ["footlab", "serve", "--host", "0.0.0.0", "--port", "8000"]
