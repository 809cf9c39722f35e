"""pcn-explorer's explorer server: FastAPI app serving checkpoints, rollouts and training runs."""
