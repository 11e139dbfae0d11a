# On the laptop: infer (GPU), estimate and the dashboard.
services:
  evcatcher:
    build: {context: ../.., dockerfile: deploy/compose/Dockerfile}
    command: ["up", "deploy/jetson-laptop.toml", "--host", "laptop"]
    network_mode: host
    stop_signal: SIGINT
    # The TLS certificates, keys and logins of deploy/jetson-laptop.toml (docs/security.md).
    volumes: ["/etc/evcatcher/pki:/etc/evcatcher/pki:ro"]
    restart: on-failure
    deploy:
      resources:
        reservations:
          devices: [{driver: nvidia, count: 1, capabilities: [gpu]}]
