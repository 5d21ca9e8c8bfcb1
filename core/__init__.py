"""The thin core: interfaces, plugin discovery, matrices, store, runner; no domain or method."""
