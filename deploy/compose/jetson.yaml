# On the Jetson: sensor and actuate, with the camera (USB) and the GPIO chip.
services:
  evcatcher:
    build: {context: ../.., dockerfile: deploy/compose/Dockerfile}
    command: ["up", "deploy/jetson-laptop.toml", "--host", "jetson"]
    network_mode: host
    stop_signal: SIGINT
    # The TLS certificates, keys and logins of deploy/jetson-laptop.toml (docs/security.md).
    volumes: ["/etc/evcatcher/pki:/etc/evcatcher/pki:ro"]
    devices: ["/dev/gpiochip0:/dev/gpiochip0", "/dev/bus/usb:/dev/bus/usb"]
    restart: on-failure
