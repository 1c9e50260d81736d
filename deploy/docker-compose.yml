# dynafleet across containers: one zenoh router, one central, N agents (here 2).
# Multicast does not cross a Docker bridge: every client connects to tcp/router:7447.
# The secure router needs credentials: central and agents get their own client config.
#   docker compose -f deploy/docker-compose.yml up --build
# On several machines, run the router where every machine can reach it and pass
# --router tcp/<router-host>:7447 to central and agents (see README.md).
services:
  router:
    image: eclipse/zenoh:1.1.0
    command: ["-c", "/deploy/zenoh-router-secure.json5"]
    working_dir: /
    volumes:
      - ./:/deploy:ro
    # zenohd resolves dictionary_file from its working directory: deploy/credentials.txt
    # is mounted as /deploy/credentials.txt.
    ports: ["7447:7447"]

  central:
    build: { context: .., dockerfile: deploy/Dockerfile }
    depends_on: [router]
    volumes: [central-state:/state]
    command: ["dynafleet", "central", "--executor", "grid", "--maze", "mazes/two_robot.maze",
              "--fleet", "lab", "--router", "tcp/router:7447",
              "--zenoh-config", "deploy/zenoh-client-central.json5",
              "--journal", "/state/central.journal", "--agents", "2"]
    restart: unless-stopped   # a restarted central replays its journal

  agent0: &agent
    build: { context: .., dockerfile: deploy/Dockerfile }
    depends_on: [router]
    volumes: [agent-state:/state]
    command: ["sh", "-c", "dynafleet agent --id 0 --trials 10 --fleet lab --router tcp/router:7447 --zenoh-config deploy/zenoh-client-agent.json5 --checkpoint /state/agent_0.ckpt --result /state/agent_0.json $$( [ -f /state/agent_0.ckpt ] && echo --resume )"]
    restart: on-failure       # a crashed agent comes back from its checkpoint

  agent1:
    <<: *agent
    command: ["sh", "-c", "dynafleet agent --id 1 --trials 10 --fleet lab --router tcp/router:7447 --zenoh-config deploy/zenoh-client-agent.json5 --checkpoint /state/agent_1.ckpt --result /state/agent_1.json $$( [ -f /state/agent_1.ckpt ] && echo --resume )"]

volumes:
  central-state: {}
  agent-state: {}
