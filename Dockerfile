# One image for every veg service; compose.yaml picks the service by its command.
FROM python:3.11-slim
RUN apt-get update && apt-get install -y --no-install-recommends libgl1 libglib2.0-0 && rm -rf /var/lib/apt/lists/*
WORKDIR /opt/veg
COPY pyproject.toml README.md ./
COPY common ./common
COPY services ./services
COPY tools ./tools
# torch is pinned first so that the range in pyproject.toml pulls nothing newer.
RUN pip install --no-cache-dir torch==2.13.0
RUN pip install --no-cache-dir .
ENTRYPOINT ["veg"]
