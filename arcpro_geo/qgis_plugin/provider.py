"""The Processing provider "arcpro-geo" (id ``arcpro``) and its setting "arcpro executable"."""
import os

from qgis.core import QgsProcessingProvider
from qgis.PyQt.QtGui import QIcon

from .algorithms import ExportRun, FilterBuildings, ReconstructBuildings

SETTING = "ARCPRO_EXECUTABLE"
_ICON = os.path.join(os.path.dirname(__file__), "icon.svg")


def _config():
    """QGIS's ProcessingConfig (the Processing plugin's settings), or None where it is not loaded."""
    try:
        from processing.core.ProcessingConfig import ProcessingConfig, Setting  # QGIS's own 'processing' plugin
    except ImportError:
        return None, None
    return ProcessingConfig, Setting


def configured_executable() -> str:
    """The value of the Processing setting 'arcpro executable' ('' when unset or unavailable)."""
    config, _ = _config()
    if config is None:
        return ""
    return str(config.getSetting(SETTING) or "")


class ArcproProvider(QgsProcessingProvider):
    def id(self):
        return "arcpro"

    def name(self):
        return "arcpro-geo"

    def longName(self):  # noqa: N802
        return "arcpro-geo: LOD2 buildings from point clouds"

    def icon(self):
        return QIcon(_ICON)

    def svgIconPath(self):  # noqa: N802
        return _ICON

    def load(self):
        config, setting = _config()
        if config is not None:
            config.settingIcons[self.name()] = self.icon()
            config.addSetting(setting(self.name(), SETTING, "arcpro executable (or its folder, e.g. a virtual "
                                      "environment); empty: $ARCPRO_EXECUTABLE, the install that built the "
                                      "plugin, then PATH", "", valuetype=setting.FILE))
            config.readSettings()
        self.refreshAlgorithms()
        return True

    def unload(self):
        config, _ = _config()
        if config is not None:
            config.removeSetting(SETTING)

    def loadAlgorithms(self):  # noqa: N802
        for alg in (ReconstructBuildings(), FilterBuildings(), ExportRun()):
            self.addAlgorithm(alg)
