"""The landing page and its assets, served by ``server.app`` (no build step, no CDN)."""
