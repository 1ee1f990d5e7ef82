"""The plugin's command-line tools (console scripts in pyproject.toml): casil-collect, casil-annotate,
casil-rollout and casil-card. Method code never imports this package."""
