# A mission with one robot per container: docker compose -f deploy/docker/compose.yaml up
# Each container listens on its own service name (Docker's DNS gives its address), which is
# what the others are told to reach it on. Not run on the machine this was written on.
x-bus: &bus
  QLACS_MISSION: m-compose
  QLACS_CONNECT: tcp/rendezvous:7447
  QLACS_LEASE_MS: "2000"

services:
  rendezvous:
    build: {context: ../.., dockerfile: deploy/docker/Dockerfile}
    image: qlacs-fleet
    command: ["router", "--listen", "tcp/rendezvous:7447"]
  coordinator:
    image: qlacs-fleet
    depends_on: [rendezvous]
    environment: {<<: *bus, QLACS_LISTEN: "tcp/coordinator:7448"}
    command: ["coordinator", "--mine", "2ee", "--robots", "3", "--report", "/home/qlacs/out/report.json"]
    volumes: ["./out:/home/qlacs/out"]
    restart: on-failure
  sensors:
    image: qlacs-fleet
    depends_on: [rendezvous]
    environment: {<<: *bus, QLACS_LISTEN: "tcp/sensors:7448"}
    command: ["sensors", "--mine", "2ee"]
  robot1:
    image: qlacs-fleet
    depends_on: [rendezvous]
    environment: {<<: *bus, QLACS_LISTEN: "tcp/robot1:7448"}
    command: ["agent", "--id", "R1"]
  robot2:
    image: qlacs-fleet
    depends_on: [rendezvous]
    environment: {<<: *bus, QLACS_LISTEN: "tcp/robot2:7448"}
    command: ["agent", "--id", "R2"]
  robot3:
    image: qlacs-fleet
    depends_on: [rendezvous]
    environment: {<<: *bus, QLACS_LISTEN: "tcp/robot3:7448"}
    command: ["agent", "--id", "R3"]
