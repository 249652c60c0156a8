"""``python -m hierfedcea.config``: rewrite pyproject's ``[tool.flwr.app.config]`` table."""

from hierfedcea.config.run import sync_pyproject

print("updated" if sync_pyproject() else "up to date")
