"""One module per ``graspsplats`` sub-command (see ``app.cli``)."""
