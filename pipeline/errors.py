"""User-facing errors: bad input that should stop a stage with one clear line (exit code 2)."""


class UserError(ValueError):
    """Bad input from a person (a file, a field, a parameter): the message is one line naming
    the file, the field and what was expected. Stages turn it into exit code 2, no traceback."""


class DataError(UserError):
    """A data artifact (Parquet, image, JSON) that is missing, malformed or of the wrong schema."""
