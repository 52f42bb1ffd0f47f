"""cf-groundstation: links, time, recording, publishing, steering and the CLI."""

__version__ = "0.1.0"
