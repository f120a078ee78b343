"""The plugin object QGIS creates: it registers the Processing provider (desktop and qgis_process)."""
from qgis.core import QgsApplication

from .provider import ArcproProvider


class ArcproPlugin:
    def __init__(self, iface):
        self.iface = iface
        self.provider = None

    def initProcessing(self):  # noqa: N802 (called by qgis_process and by initGui)
        if self.provider is None:
            self.provider = ArcproProvider()
            QgsApplication.processingRegistry().addProvider(self.provider)

    def initGui(self):  # noqa: N802
        self.initProcessing()

    def unload(self):
        if self.provider is not None:
            QgsApplication.processingRegistry().removeProvider(self.provider)
            self.provider = None
