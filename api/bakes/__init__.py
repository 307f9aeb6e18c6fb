"""The bakes domain of the API: /v1/bakes."""
