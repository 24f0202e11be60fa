# One image for every minisim service; compose.yaml picks the command of each container.

# The web page of minisim-av: three.js from npm, bundled by esbuild (services/audio_visual/web)
FROM node:20-slim AS page
WORKDIR /web
COPY services/audio_visual/web/package.json services/audio_visual/web/package-lock.json ./
RUN npm ci --no-audit --no-fund --loglevel=error
COPY services/audio_visual/web/index.html ./
COPY services/audio_visual/web/src ./src
RUN npm run build

FROM python:3.11-slim

ENV PYTHONDONTWRITEBYTECODE=1 PYTHONUNBUFFERED=1 PIP_NO_CACHE_DIR=1
WORKDIR /opt/minisim

# SUMO comes from the eclipse-sumo / libsumo wheels (dependencies of the project); it needs these libraries.
RUN apt-get update \
 && apt-get install -y --no-install-recommends libgl1 libxrender1 libxft2 libxcursor1 libxinerama1 \
 && rm -rf /var/lib/apt/lists/*

COPY pyproject.toml README.md ./
COPY services ./services
COPY config ./config
RUN pip install .
COPY --from=page /web/dist /opt/minisim/page

# Recordings and run folders go to a volume.
VOLUME ["/data"]
WORKDIR /data
CMD ["minisim", "--help"]
