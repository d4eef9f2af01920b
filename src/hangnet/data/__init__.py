"""The on-disk dataset (docs/dataset.md): a writer, a reader and the generator."""
