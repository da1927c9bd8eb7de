# The debride server and console on the simulated robot: one worker, the REST API and page on
# 8000, the 3D scene on 8080, the database, tokens and calibration on the /data volume.
FROM python:3.11-slim

ENV PYTHONDONTWRITEBYTECODE=1 PYTHONUNBUFFERED=1 PIP_NO_CACHE_DIR=1 PIP_DISABLE_PIP_VERSION_CHECK=1

RUN useradd --create-home --uid 10001 debride && mkdir /data && chown debride:debride /data

WORKDIR /app
COPY pyproject.toml README.md ./
COPY autonomy autonomy
COPY server server
COPY bench bench
COPY migrations migrations
COPY web web
# Editable, so that the page (web/) and the migrations are found beside the code.
RUN pip install -e . && chown -R debride:debride /app

USER debride
VOLUME ["/data"]
EXPOSE 8000

# Slim images have no curl: the health check is Python.
HEALTHCHECK --interval=30s --timeout=5s --start-period=20s --retries=3 \
  CMD ["python", "-c", "import sys, urllib.request; r = urllib.request.urlopen('http://127.0.0.1:8000/api/health', timeout=4); sys.exit(0 if r.status == 200 else 1)"]

# Inside the container the server listens on every interface so that its port can be
# published; publish it on the host's loopback only (see the README). The 3D scene is served
# by the same port at /scene/ (viser itself listens on the container's loopback).
CMD ["debride", "serve", "--host", "0.0.0.0", "--port", "8000", "--viser-port", "8080", \
     "--db", "/data/debride.sqlite", "--calibration", "/data/calibration.json"]
