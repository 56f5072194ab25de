# Single service for now (the environment demo). The scale-out issue adds postgres, api and worker services.
services:
  app:
    build: .
    environment:
      DUALARM_DATA_DIR: /data
      DUALARM_HOST: 0.0.0.0
    volumes:
      - dualarm-data:/data
    ports:
      - "127.0.0.1:8000:8000"
    command: ["dualarm", "serve"]

volumes:
  dualarm-data:
