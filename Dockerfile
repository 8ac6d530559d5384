# traffic-anomaly-service: the `tas` command line and HTTP service.
# Build: docker build -t traffic-anomaly-service .    Run: docker run -p 8000:8000 traffic-anomaly-service
FROM python:3.11-slim

# libsumo's wheel bundles most of its libraries but links these system ones (found with ldd on
# _libsumo.so): OpenGL/X11 client libraries, libatomic and expat.
RUN apt-get update \
    && apt-get install -y --no-install-recommends \
        libgl1 libx11-6 libxext6 libxrender1 libatomic1 libexpat1 \
    && rm -rf /var/lib/apt/lists/*

ENV PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1

WORKDIR /app
COPY pyproject.toml README.md ./
COPY observations ./observations
COPY solver ./solver
COPY sumo_scenarios ./sumo_scenarios
COPY detection ./detection
COPY service ./service
COPY experiments ./experiments
COPY tas ./tas
COPY traffic_anomaly ./traffic_anomaly
RUN pip install .

RUN useradd --create-home --uid 10001 tas
# the observation database (docs/service.md "Persistence"): /app belongs to root, so a directory
# of the service's own; mount a volume at /data to keep it beyond the container
RUN mkdir /data && chown tas:tas /data
ENV TAS_DATA_DIR=/data
USER tas
EXPOSE 8000
HEALTHCHECK --interval=10s --timeout=3s --start-period=20s --retries=3 \
    CMD ["python", "-c", "import urllib.request, sys; sys.exit(0 if urllib.request.urlopen('http://127.0.0.1:8000/healthz', timeout=2).status == 200 else 1)"]
# The embedded scenario by default; docker-compose.yml runs the API and the scenario separately.
CMD ["tas", "serve", "--host", "0.0.0.0", "--port", "8000"]
