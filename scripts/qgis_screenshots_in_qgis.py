"""Run inside QGIS desktop (``qgis --code``) by scripts/qgis_screenshots.py: takes the pictures of
docs/qgis.md from the real client. Reads its paths from the environment (SHOT_*), opens the
plugin's "Reconstruct buildings" dialog, runs the algorithm with processing.runAndLoadResults
(the index layer is added by the plugin itself), and grabs the toolbox, the dialog, the map and
the layer's attribute table to PNG files; the run's log goes into status.json."""
import json
import os
import traceback

from qgis.core import (QgsApplication, QgsCategorizedSymbolRenderer, QgsFillSymbol, QgsProject,
                       QgsRendererCategory)
from qgis.PyQt.QtCore import QTimer
from qgis.utils import iface, plugins

OUT = os.environ["SHOT_OUT"]
PARAMS = json.loads(os.environ["SHOT_PARAMS"])
STATUS = os.path.join(OUT, "status.json")
COLOURS = {"ok": "#4daf4a", "degraded": "#ff7f00", "skipped": "#bdbdbd", "failed": "#e41a1c"}
steps, state = [], {"shots": [], "error": None}


def step(fn):
    steps.append(fn)
    return fn


def save(widget, name):
    path = os.path.join(OUT, name)
    if not widget.grab().save(path):
        raise RuntimeError(f"could not save {path}")
    state["shots"].append(name)


@step
def toolbox():
    iface.mainWindow().resize(1400, 860)
    tb = plugins["processing"].toolbox
    tb.show()
    tb.raise_()
    tb.searchBox.setText("arcpro")


@step
def shot_toolbox():
    save(iface.mainWindow(), "qgis_toolbox.png")


@step
def dialog():
    import processing

    # Point files are picked with "..." > "Add File(s)..." in 3.22: the file list cannot be filled in
    # from parameters (it resolves values as map layers, and LAZ is no layer without PDAL)
    state["dialog"] = processing.createAlgorithmDialog("arcpro:reconstruct", PARAMS)
    state["dialog"].resize(900, 720)
    state["dialog"].show()


@step
def shot_dialog():
    save(state["dialog"], "qgis_reconstruct_dialog.png")
    state["dialog"].close()


@step
def run():
    import processing
    from qgis.core import QgsProcessingFeedback

    class Recording(QgsProcessingFeedback):
        def pushInfo(self, info):
            super().pushInfo(info)
            state.setdefault("log", []).append(info)

        def setProgressText(self, text):
            super().setProgressText(text)
            state.setdefault("progress", []).append(text)

    processing.runAndLoadResults("arcpro:reconstruct", PARAMS, feedback=Recording())
    layer = next((l for l in QgsProject.instance().mapLayers().values() if l.name() == "arcpro buildings"), None)
    if layer is None:
        raise RuntimeError(f"the index layer was not added: {list(QgsProject.instance().mapLayers())}")
    cats = [QgsRendererCategory(v, QgsFillSymbol.createSimple({"color": c, "outline_color": "#333333"}), v)
            for v, c in COLOURS.items()]
    layer.setRenderer(QgsCategorizedSymbolRenderer("verdict", cats))
    layer.triggerRepaint()
    state["layer"] = {"crs": layer.crs().authid(), "count": layer.featureCount(), "source": layer.source()}
    canvas = iface.mapCanvas()
    canvas.setExtent(layer.extent().buffered(10))
    canvas.refresh()
    iface.showAttributeTable(layer)


@step
def shot_map():
    for w in QgsApplication.topLevelWidgets():  # the attribute table, beside the map
        if w.isVisible() and w.metaObject().className() == "QgsAttributeTableDialog":
            w.resize(1100, 330)
            save(w, "qgis_attributes.png")
            w.close()
    save(iface.mainWindow(), "qgis_map.png")


def advance():
    try:
        if steps:
            steps.pop(0)()
            QTimer.singleShot(1500, advance)  # let the window repaint before the next grab
            return
    except Exception:
        state["error"] = traceback.format_exc()
    with open(STATUS, "w") as f:
        json.dump({k: v for k, v in state.items() if k != "dialog"}, f, indent=2)
    QgsApplication.exit(0 if state["error"] is None else 1)


iface.messageBar().clearWidgets()
QTimer.singleShot(4000, advance)
