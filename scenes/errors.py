"""The error raised for any unusable scene file or scene value."""

from __future__ import annotations

__all__ = ["SceneError"]


class SceneError(ValueError):
    """A scene is unusable. The message names the file, the prim and the attribute at fault."""

    def __init__(
        self, message: str, *, file: str | None = None, prim: str | None = None, attribute: str | None = None
    ):
        where = ", ".join(
            part
            for part in (
                f"file {file}" if file else "",
                f"prim {prim}" if prim else "",
                f"attribute {attribute}" if attribute else "",
            )
            if part
        )
        super().__init__(f"{where}: {message}" if where else message)
        self.file, self.prim, self.attribute = file, prim, attribute
