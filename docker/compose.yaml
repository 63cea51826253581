# The station behind a load balancer, with the REST IK scaled out:
#   proxy (nginx, port 8000) -> /solve, /solve/batch, /fk   -> api (N replicas, serve --api-only)
#                            -> everything else             -> station (teleop, viser, pages)
# `docker compose -f docker/compose.yaml up --build`; more replicas: DPSO_API_REPLICAS=6
# (nginx resolves the replicas when it starts: after scaling, `docker compose restart proxy`).
x-healthcheck: &healthcheck
  test: ["CMD", "python", "-c",
         "import urllib.request; urllib.request.urlopen('http://127.0.0.1:8000/healthz')"]
  interval: 10s
  timeout: 3s
  retries: 3
  start_period: 30s

services:
  station:
    build:
      context: ..
      dockerfile: docker/Dockerfile
    image: dpso-teleop:latest
    command: ["serve"]
    environment:
      # Set it in the shell or an .env file; without it the station generates one and logs it.
      DPSO_OPERATOR_TOKEN: ${DPSO_OPERATOR_TOKEN:-}
      DPSO_OBSERVER_TOKEN: ${DPSO_OBSERVER_TOKEN:-}
    volumes:
      - station-state:/var/lib/dpso
    healthcheck: *healthcheck
    restart: unless-stopped

  api:
    build:
      context: ..
      dockerfile: docker/Dockerfile
    image: dpso-teleop:latest
    command: ["serve", "--api-only", "--workers", "2"]
    deploy:
      replicas: ${DPSO_API_REPLICAS:-3}
    healthcheck: *healthcheck
    restart: unless-stopped

  proxy:
    image: nginx:1.27-alpine
    depends_on:
      station:
        condition: service_healthy
      api:
        condition: service_healthy
    ports:
      - "8000:80"
    volumes:
      - ./nginx.conf:/etc/nginx/nginx.conf:ro
    healthcheck:
      test: ["CMD", "wget", "-q", "-O", "/dev/null", "http://127.0.0.1/nginx-health"]
      interval: 10s
      timeout: 3s
      retries: 3
    restart: unless-stopped

volumes:
  station-state:
