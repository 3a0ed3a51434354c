"""Built-in semcorr plugins, registered through entry points in semcorr's pyproject.toml. Core code never imports this package."""
