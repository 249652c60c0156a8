"""The ClientApp ``flwr run .`` loads (see :mod:`hierfedcea.clients.app`)."""

from hierfedcea.clients.app import app
from hierfedcea.logs import configure_app_logging

# Loading the ClientApp imports Opacus, whose import adds a root log handler: undo it here,
# in every process Flower loads this module in (see hierfedcea.logs).
configure_app_logging()

__all__ = ["app"]
