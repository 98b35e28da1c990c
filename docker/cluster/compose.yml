# A chameleon cluster on one host (PROTOCOL.md §9.10): PostgreSQL, two servers sharing one blob
# volume, nginx in front on http://127.0.0.1:8090/. Host networking (every service on loopback).
#   docker build -f docker/Dockerfile.cpu -t chameleon:cpu .      (scripts/test-docker.sh does it)
#   docker-compose -f docker/cluster/compose.yml up -d --build
version: "3.7"
services:
  postgres:
    build: { context: ../.., dockerfile: docker/cluster/Dockerfile.postgres, network: host }
    image: chameleon-postgres:15
    network_mode: host
    environment: { PGPORT: "5433" }
    volumes: [ "pgdata:/var/lib/postgresql/data" ]
  s1: &server
    image: chameleon:cpu
    network_mode: host
    depends_on: [ postgres ]
    restart: on-failure   # until PostgreSQL accepts connections
    volumes: [ "blobs:/var/lib/chameleon/blobs" ]
    command: [ "chameleon", "serve", "--host", "127.0.0.1", "--port", "8081", "--server-name", "s1",
               "--data", "postgres://chameleon@127.0.0.1:5433/chameleon", "--blobs", "/var/lib/chameleon/blobs",
               "--web", "/usr/share/chameleon/web_client" ]
  s2:
    <<: *server
    command: [ "chameleon", "serve", "--host", "127.0.0.1", "--port", "8082", "--server-name", "s2",
               "--data", "postgres://chameleon@127.0.0.1:5433/chameleon", "--blobs", "/var/lib/chameleon/blobs",
               "--web", "/usr/share/chameleon/web_client" ]
  router:
    build: { context: ../.., dockerfile: docker/cluster/Dockerfile.router, network: host }
    image: chameleon-router:1
    network_mode: host
    depends_on: [ s1, s2 ]
volumes:
  pgdata: {}
  blobs: {}
