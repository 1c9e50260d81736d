# dynafleet across containers: one zenoh router, one central, N agents (here 2), each process
# with its own credential and access control per key (DESIGN §14). First generate the files
# (never committed; deploy/secure/ is ignored by git):
#   dynafleet secure-config --agents 2 --fleet lab --out deploy/secure \
#       --endpoint tls/router:7447 --tls --mount /secure
#   docker compose -f deploy/docker-compose.yml up --build
# Multicast does not cross a Docker bridge: every client connects to tls/router:7447. On several
# machines, run the router where every machine can reach it, generate with
# --endpoint tls/<router-host>:7447 and copy each machine only its own <role>.json5 and tls/
# files (see README.md).
services:
  router:
    build: { context: .., dockerfile: deploy/Dockerfile }
    command: ["dynafleet", "router", "--listen", "tls/0.0.0.0:7447",
              "--zenoh-config", "/secure/router.json5"]
    volumes:
      - ./secure:/secure:ro
    ports: ["7447:7447"]

  central:
    build: { context: .., dockerfile: deploy/Dockerfile }
    depends_on: [router]
    volumes: [central-state:/state, ./secure:/secure:ro]
    command: ["dynafleet", "central", "--executor", "grid", "--maze", "mazes/two_robot.maze",
              "--fleet", "lab", "--router", "tls/router:7447",
              "--zenoh-config", "/secure/central.json5",
              "--journal", "/state/central.journal", "--agents", "2"]
    restart: unless-stopped   # a restarted central replays its journal

  agent0: &agent
    build: { context: .., dockerfile: deploy/Dockerfile }
    depends_on: [router]
    volumes: [agent-state:/state, ./secure:/secure:ro]
    command: ["sh", "-c", "dynafleet agent --id 0 --trials 10 --fleet lab --router tls/router:7447 --zenoh-config /secure/agent-0.json5 --checkpoint /state/agent_0.ckpt --result /state/agent_0.json $$( [ -f /state/agent_0.ckpt ] && echo --resume )"]
    restart: on-failure       # a crashed agent comes back from its checkpoint

  agent1:
    <<: *agent
    command: ["sh", "-c", "dynafleet agent --id 1 --trials 10 --fleet lab --router tls/router:7447 --zenoh-config /secure/agent-1.json5 --checkpoint /state/agent_1.ckpt --result /state/agent_1.json $$( [ -f /state/agent_1.ckpt ] && echo --resume )"]

volumes:
  central-state: {}
  agent-state: {}
