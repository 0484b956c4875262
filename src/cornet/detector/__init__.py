"""The generic corner detector: Faster R-CNN with a control-point branch."""
