"""The ClientApp ``flwr run .`` loads (see :mod:`hierfedcea.clients.app`)."""

from hierfedcea.clients.app import app

__all__ = ["app"]
