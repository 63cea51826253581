services:
  station:
    build:
      context: ..
      dockerfile: docker/Dockerfile
    ports:
      - "8000:8000"
    environment:
      # Set it in the shell or an .env file; without it the station generates one and logs it.
      DPSO_OPERATOR_TOKEN: ${DPSO_OPERATOR_TOKEN:-}
    restart: unless-stopped
