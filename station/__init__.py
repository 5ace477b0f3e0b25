"""The operator station: FastAPI server, G29 input and force feedback, operator wave port and
Smith predictor, zenoh adapter, recorder, viser live view, and the experiment bench CLI."""
