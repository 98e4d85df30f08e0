# The trainer in a container, as the seed's chapter 2 runs its training: with a restart policy
# and the run folder on a volume, a crash or a lost connection does not lose the run, because
# the command resumes the folder's run when it holds one (--resume auto).
#
#   podman build -t a3c-zmq --build-arg EXTRAS=atari .           # or docker build
#   podman run -d --restart unless-stopped -v a3c-runs:/runs a3c-zmq \
#       launch --workers 2 --env PongNoFrameskip-v4 --target-return 18 \
#       --run-dir /runs/pong --resume auto --plain
#
# BASE: any Debian or Ubuntu image with Python 3.10+ (scripts/container_check.sh builds one
# from debootstrap where no registry can be reached). TORCH_INDEX: where the CPU build of
# torch comes from (PyPI's default build is the multi-GB CUDA one). EXTRAS: the project's
# extras (atari, minatar, doom, mujoco, box2d, ray, ...; comma-separated, empty for none).
ARG BASE=docker.io/library/python:3.11-slim-bookworm
FROM ${BASE}
ARG EXTRAS=""
ARG TORCH_INDEX=https://download.pytorch.org/whl/cpu
ARG FIND_LINKS=""
ARG CA_CERT=""
ENV PYTHONUNBUFFERED=1 PIP_DISABLE_PIP_VERSION_CHECK=1 VIRTUAL_ENV=/opt/a3c
RUN python3 -m venv /opt/a3c
ENV PATH=/opt/a3c/bin:$PATH
WORKDIR /opt/a3c-zmq
# torch first, alone, so a code change does not download it again
# (as environment variables, so that pip's build-isolation subprocess gets them too)
RUN if [ -n "$FIND_LINKS" ]; then export PIP_FIND_LINKS="$FIND_LINKS"; fi; \
    if [ -n "$CA_CERT" ]; then export PIP_CERT="$CA_CERT"; fi; \
    pip install --no-cache-dir --extra-index-url "$TORCH_INDEX" "torch>=2.3,<2.14"
COPY pyproject.toml README.md ./
COPY a3c ./a3c
COPY learner ./learner
COPY workers ./workers
COPY envs ./envs
RUN if [ -n "$FIND_LINKS" ]; then export PIP_FIND_LINKS="$FIND_LINKS"; fi; \
    if [ -n "$CA_CERT" ]; then export PIP_CERT="$CA_CERT"; fi; \
    pip install --no-cache-dir ".${EXTRAS:+[$EXTRAS]}"
VOLUME /runs
WORKDIR /runs
# SIGTERM (podman stop, docker stop) stops the run cleanly: a final checkpoint, then exit
STOPSIGNAL SIGTERM
ENTRYPOINT []
CMD ["launch", "--workers", "2", "--env", "CartPole-v1", "--run-dir", "/runs/cartpole", \
     "--resume", "auto", "--plain"]
