"""Running scenarios: the ground loop, process orchestration, the in-process runner, the demo."""
