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

# The dependencies in a layer of their own, from pyproject.toml alone: a change to the code does not reinstall them.
COPY pyproject.toml ./
RUN python -c "import tomllib; print('\n'.join(tomllib.load(open('pyproject.toml', 'rb'))['project']['dependencies']))" \
      > /tmp/requirements.txt \
 && pip install -r /tmp/requirements.txt \
 && rm /tmp/requirements.txt

# The code. Editable: services/ keeps its place beside config/, where it reads its defaults (services.common.params
# CONFIG_DIR is the folder next to services/; a copy into site-packages would not find it).
COPY README.md ./
COPY config ./config
COPY services ./services
RUN pip install --no-deps -e .
# The compiled kernels (services/common/jit.py) once, at build, into a cache the service user owns (below): a
# container's services load them at start instead of compiling them.
ENV NUMBA_CACHE_DIR=/opt/minisim/numba-cache
RUN python -m services.common.jit
COPY --from=page /web/dist /opt/minisim/page

# Not root: a user of its own with a fixed uid (a folder bind-mounted from the host must be writable by 10001),
# owning /data. A new volume mounted on /data/run or /data/certs starts as a copy of that folder, owner included.
RUN useradd --uid 10001 --user-group --no-create-home --home-dir /data --shell /usr/sbin/nologin minisim \
 && mkdir -p /data/run /data/certs \
 && chown -R 10001:10001 /data /opt/minisim/numba-cache
USER 10001:10001
WORKDIR /data
CMD ["minisim", "--help"]
