"""One router per resource. Routes are thin: they parse, call one service, and shape the response."""
