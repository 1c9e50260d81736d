# The dynafleet image for the router, central and agents (one eclipse-zenoh version for all).
FROM python:3.11-slim
WORKDIR /app
COPY pyproject.toml README.md ./
COPY fleet ./fleet
COPY central ./central
COPY simworld ./simworld
COPY mazes ./mazes
COPY deploy ./deploy
RUN pip install --no-cache-dir .
