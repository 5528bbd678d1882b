# One image for every role (router, coordinator, sensors, agent); build from the repository:
#   docker build -f deploy/docker/Dockerfile -t qlacs-fleet .
# Not built or run on the machine this was written on (no Docker engine there).
FROM python:3.11-slim
RUN useradd --create-home --uid 1000 qlacs
WORKDIR /src
COPY pyproject.toml README.md ./
COPY qlacs_kernel qlacs_kernel
COPY robot_agent robot_agent
COPY coordinator coordinator
COPY sensor_sim sensor_sim
COPY deploy deploy
RUN pip install --no-cache-dir . && rm -rf /src
USER qlacs
WORKDIR /home/qlacs
ENTRYPOINT ["qlacs"]
CMD ["--help"]
