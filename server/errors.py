"""Domain errors of the study service; the routes turn them into HTTP answers."""


class ServiceError(Exception):
    status_code = 400

    def __init__(self, message: str, **extra):
        super().__init__(message)
        self.message = message
        self.extra = extra


class NotFound(ServiceError):
    status_code = 404


class Conflict(ServiceError):
    """An illegal state transition or a contradicting second vote (409, with the current state)."""

    status_code = 409


class InvalidInput(ServiceError):
    status_code = 422
