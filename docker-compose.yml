# PostgreSQL, the refpath app (migrates the database on start), a Dask scheduler and two
# workers, all sharing one store volume. Build the UI first (`make setup` runs
# `npm run build`, giving frontend/dist), then: docker compose up --build
# Put a TLS reverse proxy in front of port 8000 and add --secure-cookies to the app's command.
x-refpath: &refpath
  build: .
  image: refpath:latest
  environment:
    REFPATH_DATABASE_URL: postgresql+psycopg://refpath:refpath@db:5432/refpath
    REFPATH_SCHEDULER: tcp://scheduler:8786
    REFPATH_DATA_DIR: /data
  volumes:
    - store:/data
  restart: unless-stopped

services:
  db:
    image: postgres:16
    environment:
      POSTGRES_USER: refpath
      POSTGRES_PASSWORD: refpath
      POSTGRES_DB: refpath
    volumes:
      - pgdata:/var/lib/postgresql/data
    healthcheck:
      test: ["CMD-SHELL", "pg_isready -U refpath -d refpath"]
      interval: 5s
      retries: 20
    restart: unless-stopped

  scheduler:
    <<: *refpath
    command: ["dask", "scheduler", "--port", "8786", "--dashboard-address", ":8787"]

  worker1:
    <<: *refpath
    command: ["refpath", "worker", "tcp://scheduler:8786"]
    depends_on: [scheduler, db]

  worker2:
    <<: *refpath
    command: ["refpath", "worker", "tcp://scheduler:8786"]
    depends_on: [scheduler, db]

  app:
    <<: *refpath
    command: ["refpath", "serve", "--host", "0.0.0.0", "--port", "8000"]
    ports:
      - "8000:8000"
    depends_on:
      db:
        condition: service_healthy
      scheduler:
        condition: service_started

volumes:
  store:
  pgdata:
