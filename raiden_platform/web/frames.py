"""Frame pictures: `/episodes/<id>/rgb/<camera>/<frame>.png` (the processed PNG as it is, or a
thumbnail with `?thumb=1`) and `/episodes/<id>/depth/<camera>/<frame>.png?lo=MM&hi=MM` (the
uint16 depth in a colour map over that range). The camera must be one of the episode's and
the frame a number; the file is read through `ProcessedFiles`, which refuses any path out of
the data dir or the store."""

from __future__ import annotations

from starlette.requests import Request
from starlette.responses import Response

from raiden_platform.conversion import layout
from raiden_platform.db.engine import session_scope
from raiden_platform.db.models import Episode
from raiden_platform.errors import InvalidNameError, NotFoundError, StorageError
from raiden_platform.web import images
from raiden_platform.web.config import Renderer, WebConfig
from raiden_platform.web.episode_view import safe_camera
from raiden_platform.web.pages import parse_episode_id

KINDS = {"rgb": layout.RGB_DIR, "depth": layout.DEPTH_DIR}
MAX_FRAME = 10_000_000


def _plain(status: int, text: str) -> Response:
    return Response(text + "\n", status_code=status, media_type="text/plain; charset=utf-8")


def _int(request: Request, name: str) -> int | None:
    value = request.query_params.get(name)
    if value is None:
        return None
    if not value.isdigit() or len(value) > 6:
        raise InvalidNameError(f"{name} must be a whole number of millimetres")
    return int(value)


def frame_image(request: Request, config: WebConfig, renderer: Renderer) -> Response:
    params = request.path_params
    episode_id = parse_episode_id(params["episode_id"])
    kind, camera, frame = params["kind"], params["camera"], params["frame"]
    if episode_id is None or kind not in KINDS:
        return _plain(404, "no such picture")
    if safe_camera(camera) is None or not frame.isdigit() or int(frame) > MAX_FRAME:
        return _plain(400, "refused: the camera must be a plain name and the frame a number")
    thumb = request.query_params.get("thumb") == "1"
    try:
        scale = None
        if kind == "depth":
            low, high = _int(request, "lo"), _int(request, "hi")
            scale = images.DepthRange.checked(low or 0, high or 5000)
        with session_scope(config.sessions) as session:
            episode = session.get(Episode, episode_id)
            if episode is None:
                return _plain(404, "unknown episode")
            if camera not in (episode.cameras or []):
                return _plain(404, f"the episode has no camera {camera!r}")
            where = config.files.locate(session, episode_id, episode.processed_path)
            path = f"{KINDS[kind]}/{camera}/{layout.frame_file(int(frame))}"
            data = config.files.read(session, where, path)
        if scale is not None:
            data = images.colour_depth(data, scale, images.THUMB_WIDTH if thumb else None)
        elif thumb:
            data = images.thumbnail(data)
    except InvalidNameError as exc:
        return _plain(400, f"refused: {exc}")
    except NotFoundError as exc:
        return _plain(404, str(exc))
    except StorageError as exc:
        return _plain(502, f"the object store failed: {exc}")
    return Response(data, media_type="image/png",
                    headers={"cache-control": "private, max-age=300"})  # fmt: skip
