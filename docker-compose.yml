# The API and a SUMO scenario that streams into it over HTTP.
#   docker compose up --build      then: curl localhost:8000/v1/anomalies
services:
  api:
    build:
      context: .
      dockerfile: Dockerfile
    image: traffic-anomaly-service:latest
    command: ["tas", "serve", "--no-scenario", "--host", "0.0.0.0", "--port", "8000"]
    ports:
      - "8000:8000"
    environment:
      TAS_WINDOW__LENGTH_S: "300"
      TAS_SOLVER__PERIOD_S: "5"
      # TAS_API_TOKEN: "change-me"   # then give the scenario the same token (below)
    healthcheck:
      test: ["CMD", "python", "-c", "import urllib.request, sys; sys.exit(0 if urllib.request.urlopen('http://127.0.0.1:8000/healthz', timeout=2).status == 200 else 1)"]
      interval: 10s
      timeout: 3s
      retries: 5
      start_period: 20s
    restart: unless-stopped

  scenario:
    image: traffic-anomaly-service:latest
    depends_on:
      api:
        condition: service_healthy
    command: ["tas", "simulate", "--seconds", "3600", "--seed", "1", "--anomaly-rate", "0.1",
              "--anomaly-profile", "mixed", "--post", "http://api:8000",
              "--source", "compose-scenario"]
    # environment:
    #   TAS_API_TOKEN: "change-me"
    # a restart posts from t = 0 again: the same --source makes it the next run of this producer
    restart: on-failure
