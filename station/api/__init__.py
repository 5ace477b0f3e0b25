"""The station's HTTP and WebSocket API, split by concern."""
