"""footlab's edge: the REST API and CLI (later the live lab) that turn requests into ``sim`` calls."""
