"""The paper's networks, model directories and the prediction API (docs/models.md)."""
