# The skyrail image: one image for every skyrail process (router, coordinator, scene, agents,
# monitor and the operator tools). Build it from the checkout's top level, which is what
# deploy/docker-compose.yml does:
#
#   docker build -f deploy/Dockerfile -t skyrail .
#   docker run --rm --init skyrail demo --out /tmp/out          # = skyrail demo ...
#   docker run --rm --init --network host skyrail monitor --connect tcp/ROUTER:7447
#
# The MPCC solver is compiled with gcc the first time a shot's problem shape is flown and is
# cached under $SKYRAIL_CACHE (/var/cache/skyrail, a volume): later starts load it in ms.
FROM python:3.11-slim-bookworm

ENV PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1 \
    MPLBACKEND=Agg \
    SKYRAIL_CACHE=/var/cache/skyrail

# gcc and the C library headers are needed at run time, not only to build: the solver is
# generated as C by CasADi and compiled on first start (then cached in the volume).
RUN apt-get update \
 && apt-get install -y --no-install-recommends gcc libc6-dev \
 && rm -rf /var/lib/apt/lists/*

# A non-root user that owns only the solver cache (the checkout under /opt/skyrail stays
# read-only to it). The cache directory exists, owned by it, before the VOLUME below, so a new
# named volume mounted there starts out writable by that user.
RUN groupadd --system --gid 10001 skyrail \
 && useradd --system --uid 10001 --gid skyrail --create-home --home-dir /home/skyrail \
        --shell /usr/sbin/nologin skyrail \
 && mkdir -p /var/cache/skyrail \
 && chown skyrail:skyrail /var/cache/skyrail

# skyrail runs from the checkout's copy under /opt/skyrail (on PYTHONPATH), not from an installed
# copy of it: `skyrail` is `python -m studio.cli`, and the entrypoint makes `docker run IMAGE demo`
# run `skyrail demo` and also accepts a whole `skyrail ...` command line (every service in
# deploy/docker-compose.yml is written that way).
ENV PYTHONPATH=/opt/skyrail
RUN printf '%s\n' \
        '#!/bin/sh' \
        '# skyrail: the command line of the checkout under /opt/skyrail.' \
        'exec python -m studio.cli "$@"' \
        > /usr/local/bin/skyrail \
 && chmod 755 /usr/local/bin/skyrail
RUN printf '%s\n' \
        '#!/bin/sh' \
        '# skyrail image entrypoint: "IMAGE demo" and "IMAGE skyrail demo" both run "skyrail demo".' \
        'if [ "$1" = skyrail ]; then shift; fi' \
        'exec skyrail "$@"' \
        > /usr/local/bin/skyrail-entrypoint \
 && chmod 755 /usr/local/bin/skyrail-entrypoint

# The working directory is the checkout's copy, so the relative paths the compose file uses
# (shots/demo.toml, deploy/zenoh/client.json5) mean the same inside the image as at the top of a
# checkout. Dependencies first, from deploy/requirements.txt (pyproject.toml's [project]
# dependencies; a test keeps them equal): their layer is rebuilt only when that list changes, not
# for an edit elsewhere in pyproject.toml or the README.
WORKDIR /opt/skyrail
COPY deploy/requirements.txt /tmp/requirements.txt
RUN pip install -r /tmp/requirements.txt \
 && pip check \
 && rm /tmp/requirements.txt

# Everything above is cached until the dependencies change, and what follows up to the checkout's
# copy too. The legacy builder (Docker 20.10, no BuildKit) makes a container for every instruction
# after the first one that misses the cache, metadata ones as well, and on the vfs storage driver
# each costs a whole copy of the image (about 25 s here): so the checkout's copy comes last, after
# the user (its files stay root's, read-only to the user).
VOLUME ["/var/cache/skyrail"]
# The Zenoh router's port (only the router listens; every other process connects out).
EXPOSE 7447/tcp
ENTRYPOINT ["skyrail-entrypoint"]
CMD ["--help"]
USER skyrail
COPY . .
