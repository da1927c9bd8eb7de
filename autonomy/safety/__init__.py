"""The robot's safety layer, apart from the planner: it watches what the servo is about to do."""
