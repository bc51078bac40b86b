"""Stages: one step of a pipeline each, over the streams of one dataset."""
