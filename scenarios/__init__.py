"""Data only: the built-in scenarios, vehicles and gains, installed as the package ``sitl.builtin``.

This file makes the folder a regular package so that ``importlib.resources`` finds it in every kind of
install (wheel, editable); :mod:`sitl.catalog` reads it. Nothing here is code.
"""
