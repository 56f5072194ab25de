# Single service for now (the environment demo). The scale-out issue adds postgres, api and worker services.
services:
  app:
    build: .
    environment:
      DUALARM_DATA_DIR: /data
    volumes:
      - dualarm-data:/data
    command: ["dualarm", "env-demo"]

volumes:
  dualarm-data:
