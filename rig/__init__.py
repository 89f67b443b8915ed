"""Shared rig model: configuration schema and loader, Stewart kinematics, errors."""
