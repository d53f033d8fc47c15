# refpath server image: the API, and (with another command) Dask scheduler and workers.
FROM python:3.11-slim
RUN apt-get update && DEBIAN_FRONTEND=noninteractive apt-get install -y --no-install-recommends \
        libusb-1.0-0 libgl1 libgomp1 proj-data && rm -rf /var/lib/apt/lists/*
WORKDIR /app
COPY requirements.lock pyproject.toml README.md ./
RUN pip install --no-cache-dir -r requirements.lock
COPY backend ./backend
COPY migrations ./migrations
COPY alembic.ini ./
COPY frontend/dist ./frontend/dist
RUN pip install --no-cache-dir --no-deps -e .
ENV REFPATH_DATA_DIR=/data
EXPOSE 8000
CMD ["refpath", "serve", "--host", "0.0.0.0", "--port", "8000"]
