"""Configured limits on settings. (Upload, zip and triangle limits are checked as the files come in.)"""
from __future__ import annotations

from baker.settings import BakeSettings

from .config import ServiceConfig
from .errors import LimitExceeded


def check_settings(settings: BakeSettings, config: ServiceConfig) -> None:
    w, h = settings.size
    if max(w, h) > config.max_map_size:
        raise LimitExceeded(f"settings.size {w}x{h} is over the limit of {config.max_map_size} texels a side "
                            "(MESHBAKE_MAX_MAP_SIZE)", limit="MESHBAKE_MAX_MAP_SIZE", value=config.max_map_size,
                            status=422, field="settings.size")
    if settings.samples > config.max_samples:
        raise LimitExceeded(f"settings.samples {settings.samples} is over the limit of {config.max_samples} "
                            "(MESHBAKE_MAX_SAMPLES)", limit="MESHBAKE_MAX_SAMPLES", value=config.max_samples,
                            status=422, field="settings.samples")
    if settings.ao_rays > config.max_ao_rays:
        raise LimitExceeded(f"settings.ao_rays {settings.ao_rays} is over the limit of {config.max_ao_rays} "
                            "(MESHBAKE_MAX_AO_RAYS)", limit="MESHBAKE_MAX_AO_RAYS", value=config.max_ao_rays,
                            status=422, field="settings.ao_rays")
