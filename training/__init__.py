"""Runnable entry points (``joint.py``, ``marl.py``) and their shared utilities."""
