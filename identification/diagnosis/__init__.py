"""Sim-to-real gap diagnosis: where the gap lies, which unmodelled effect explains it, how far it shrinks held out."""
