"""The model-based fine stage: references, QP differential IK, backends, refiners."""
