"""Deployment: the app on a real SuperLink and SuperNodes (TLS, node authentication).

- :mod:`~hierfedcea.deploy.certs`: a throwaway CA, the SuperLink's certificate, node keys;
- :mod:`~hierfedcea.deploy.local`: a SuperLink and N SuperNodes on loopback, and a run;
- :mod:`~hierfedcea.deploy.warm`: a warm ClientApp executor per SuperNode.

``python -m hierfedcea.deploy`` (``scripts/deploy_local.sh``) runs the app that way; see
``docs/deployment.md``.
"""

from __future__ import annotations

from hierfedcea.deploy.local import CONNECTION, LocalDeployment, Node

__all__ = ["CONNECTION", "LocalDeployment", "Node"]
