"""Geometry shared by every tool: windings, ray walks through a BSP tree."""
