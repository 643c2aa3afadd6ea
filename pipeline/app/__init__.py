"""The application on top of the stages: the CLI, the runner that chains the stages, batch runs,
reports, exports and the demo."""
