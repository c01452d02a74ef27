"""External controller plugins used by the node tests."""
