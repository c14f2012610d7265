"""LeWAM onboard runtime for Python (docs/python.md).

Policy runs a .lwm weight file (the same runtime as lewam-infer / lewam-run); export() turns an upstream checkpoint
into one (lewam-export); inspect() reads a file's header, config, task names and tensor directory. Runtime failures
raise lewam.Error (a RuntimeError) with the runtime's message; argument mistakes raise TypeError / ValueError.
"""
from ._lewam import Error, Policy, export, inspect, supported_isas

__all__ = ["Error", "Policy", "export", "inspect", "supported_isas"]
