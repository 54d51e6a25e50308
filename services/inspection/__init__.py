"""Inspection: Structure-from-Motion and dense reconstruction of tunnel imagery."""
