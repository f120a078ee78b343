"""The provider's algorithms: each builds an ``arcpro`` command line from its typed parameters,
runs it (``arcpro_cli.run_arcpro``), reports its progress to QgsProcessingFeedback and loads the
index GeoPackage it wrote as a layer. Cancel sends the run SIGINT: it checkpoints, exits 130, and
the same algorithm with the same run folder resumes it."""
import json
import os

from qgis.core import (QgsProcessing, QgsProcessingAlgorithm, QgsProcessingContext, QgsProcessingException,
                       QgsProcessingOutputVectorLayer, QgsProcessingParameterCrs,
                       QgsProcessingParameterDefinition, QgsProcessingParameterEnum,
                       QgsProcessingParameterFeatureSource, QgsProcessingParameterField, QgsProcessingParameterFile,
                       QgsProcessingParameterFileDestination, QgsProcessingParameterFolderDestination,
                       QgsProcessingParameterMultipleLayers, QgsProcessingParameterNumber,
                       QgsProcessingParameterString)
from qgis.PyQt.QtGui import QIcon

from .arcpro_cli import EXIT_PARTIAL, ArcproNotFound, find_arcpro, run_arcpro

FORMATS = ("cityjson", "cityjsonseq", "citygml", "usd", "gpkg", "parquet", "glb", "obj")
INDEX_LAYER = "buildings"  # the layer of arcpro's index GeoPackage (docs/formats.md)
_ICON = os.path.join(os.path.dirname(__file__), "icon.svg")
#: suffixes arcpro filter reads, longest first (a .city.json file is CityJSON, not plain JSON)
_FILTER_SUFFIXES = (".city.jsonl", ".city.json", ".jsonl", ".json", ".usda", ".usdc", ".usd", ".gml", ".gpkg",
                    ".parquet")


def _suffix(path: str) -> str:
    low = path.lower()
    return next((s for s in _FILTER_SUFFIXES if low.endswith(s)), os.path.splitext(path)[1])


def _advanced(param):
    param.setFlags(param.flags() | QgsProcessingParameterDefinition.FlagAdvanced)
    return param


class _ArcproAlgorithm(QgsProcessingAlgorithm):
    """Running arcpro: progress events to the feedback, other lines to the log, errors raised."""

    def group(self):
        return ""

    def groupId(self):  # noqa: N802
        return ""

    def icon(self):
        return QIcon(_ICON)

    def createInstance(self):  # noqa: N802
        return type(self)()

    def _executable(self) -> str:
        from .provider import configured_executable

        try:
            return find_arcpro(configured_executable())
        except ArcproNotFound as e:
            raise QgsProcessingException(str(e))

    def _run(self, args, feedback):
        exe = self._executable()
        feedback.pushCommandInfo(" ".join([exe, *map(str, args)]))

        def on_event(ev):
            kind = ev.get("event")
            if kind == "progress":
                done, total, stage = ev.get("done") or 0, ev.get("total"), ev.get("stage", "")
                if stage == "buildings" and total:
                    feedback.setProgress(100.0 * done / total)
                feedback.setProgressText(f"{stage}: {done}" + (f" of {total}" if total else ""))
            elif kind == "start":
                resumed = f", {ev['recorded']} already recorded: resuming" if ev.get("recorded") else ""
                feedback.pushInfo(f"{ev.get('footprints')} footprints, {ev.get('pending')} to reconstruct{resumed}")
            elif kind == "interrupted":
                feedback.pushInfo(f"stopped: {ev.get('recorded')} of {ev.get('footprints')} buildings recorded")
            elif kind == "finished":
                feedback.pushInfo("finished: " + ", ".join(f"{k} {v}" for k, v in (ev.get("counts") or {}).items()))

        def on_line(stream, line):
            if not line.strip():
                return
            if stream == "stderr" and ": error: " in line:
                feedback.reportError(line)
            else:
                feedback.pushInfo(line)

        result = run_arcpro(exe, args, on_event=on_event, on_line=on_line, is_canceled=feedback.isCanceled)
        if result.cancelled:
            feedback.pushInfo("cancelled: the run stopped cleanly; run the algorithm again with the same run "
                              "folder to resume it")
        elif result.returncode == EXIT_PARTIAL:
            feedback.pushWarning("finished, but some buildings failed (they keep their LOD1 fallback where one "
                                 "could be built): see the verdict and reason attributes")
        elif result.returncode != 0:
            raise QgsProcessingException(f"arcpro exited with code {result.returncode}: {result.error}")
        return result

    def _load_index(self, gpkg, context, name, output_name):
        uri = f"{gpkg}|layername={INDEX_LAYER}"
        context.addLayerToLoadOnCompletion(uri, QgsProcessingContext.LayerDetails(name, context.project(),
                                                                                  output_name))
        return uri


class ReconstructBuildings(_ArcproAlgorithm):
    POINTS, FOOTPRINTS, ID_FIELD, POINTS_CRS = "POINTS", "FOOTPRINTS", "ID_FIELD", "POINTS_CRS"
    FORMATS, WORKERS, MODEL, BATCH_POINTS = "FORMATS", "WORKERS", "MODEL", "BATCH_POINTS"
    OUTPUT, INDEX = "OUTPUT", "INDEX"

    def name(self):
        return "reconstruct"

    def displayName(self):  # noqa: N802
        return "Reconstruct buildings"

    def shortHelpString(self):  # noqa: N802
        return ("Runs arcpro run: the points are assigned to the footprints, each building's architectural "
                "program is predicted by the model and compiled to an LOD2 solid; every footprint gets a verdict "
                "(ok, degraded, skipped, failed). The run folder holds the chosen formats; its index GeoPackage "
                "(always written) is added to the map. Cancel stops the run cleanly: running again with the same "
                "run folder resumes it.")

    def initAlgorithm(self, config=None):  # noqa: N802
        self.addParameter(QgsProcessingParameterMultipleLayers(
            self.POINTS, "Point cloud files (LAS/LAZ, PLY, PCD, XYZ; several form one cloud)", QgsProcessing.TypeFile))
        self.addParameter(QgsProcessingParameterFeatureSource(
            self.FOOTPRINTS, "Building footprints", [QgsProcessing.TypeVectorPolygon]))
        self.addParameter(QgsProcessingParameterField(
            self.ID_FIELD, "Footprint id field (default: auto-detected)", parentLayerParameterName=self.FOOTPRINTS,
            optional=True))
        self.addParameter(QgsProcessingParameterCrs(
            self.POINTS_CRS, "CRS of the points, when the files have none", optional=True))
        self.addParameter(QgsProcessingParameterEnum(
            self.FORMATS, "Output formats (the GeoPackage index is always written)", options=list(FORMATS),
            allowMultiple=True, defaultValue=[FORMATS.index("cityjson"), FORMATS.index("gpkg")]))
        self.addParameter(QgsProcessingParameterNumber(
            self.WORKERS, "Worker processes (1 = in-process)", QgsProcessingParameterNumber.Integer,
            defaultValue=1, minValue=1))
        self.addParameter(_advanced(QgsProcessingParameterFile(
            self.MODEL, "Model checkpoint (.safetensors; default: the shipped model)",
            extension="safetensors", optional=True)))
        self.addParameter(_advanced(QgsProcessingParameterNumber(
            self.BATCH_POINTS, "Points per model batch", QgsProcessingParameterNumber.Integer,
            defaultValue=200000, minValue=1)))
        self.addParameter(QgsProcessingParameterFolderDestination(self.OUTPUT, "Run folder"))
        self.addOutput(QgsProcessingOutputVectorLayer(self.INDEX, "Buildings (index GeoPackage)"))

    def processAlgorithm(self, parameters, context, feedback):  # noqa: N802
        points = self.parameterAsFileList(parameters, self.POINTS, context)
        if not points:
            raise QgsProcessingException("no point cloud file given (Point cloud files)")
        footprints, layer = self.parameterAsCompatibleSourceLayerPathAndLayerName(
            parameters, self.FOOTPRINTS, context, ["gpkg", "shp", "geojson"], "gpkg", feedback)
        out = self.parameterAsString(parameters, self.OUTPUT, context)
        formats = [FORMATS[i] for i in self.parameterAsEnums(parameters, self.FORMATS, context)]
        if "gpkg" not in formats:
            formats.append("gpkg")
        args = ["run", "--points", *points, "--footprints", footprints, "--out", out, "--formats", ",".join(formats),
                "--workers", self.parameterAsInt(parameters, self.WORKERS, context),
                "--batch-points", self.parameterAsInt(parameters, self.BATCH_POINTS, context),
                "--progress", "json", "--quiet"]
        if layer:
            args += ["--footprint-layer", layer]
        id_field = self.parameterAsString(parameters, self.ID_FIELD, context)
        if id_field:
            args += ["--id-field", id_field]
        crs = self.parameterAsCrs(parameters, self.POINTS_CRS, context)
        if crs.isValid():
            args += ["--points-crs", crs.authid() or crs.toWkt()]
        model = self.parameterAsFile(parameters, self.MODEL, context)
        if model:
            args += ["--model", model]
        result = self._run(args, feedback)
        if result.cancelled:
            return {self.OUTPUT: out, self.INDEX: None}
        finished = [e for e in result.events if e.get("event") == "finished"]
        outputs = (finished[-1].get("outputs") if finished else None) or _report_outputs(out)
        gpkg = outputs.get("gpkg")
        if not gpkg or not os.path.isfile(gpkg):
            raise QgsProcessingException(f"arcpro run finished but wrote no index GeoPackage in {out}")
        return {self.OUTPUT: out, self.INDEX: self._load_index(gpkg, context, "arcpro buildings", self.INDEX)}


def _report_outputs(run_dir):
    try:
        with open(os.path.join(run_dir, "report.json"), encoding="utf-8") as f:
            return json.load(f).get("outputs") or {}
    except (OSError, ValueError):
        return {}


class FilterBuildings(_ArcproAlgorithm):
    INPUT, WHERE, OUTPUT = "INPUT", "WHERE", "OUTPUT"

    def name(self):
        return "filter"

    def displayName(self):  # noqa: N802
        return "Filter buildings by program"

    def shortHelpString(self):  # noqa: N802
        return ("Runs arcpro filter: keeps the buildings whose architectural programs satisfy the expression, e.g. "
                "layers >= 2 and max_height > 20, or any(l in layers: l.children >= 2) (docs/filter.md). The input "
                "is a run's index GeoPackage or one of its city files (.city.json, .city.jsonl, .usda, .gml, "
                ".parquet); the output has the input's format. A GeoPackage output is added to the map.")

    def initAlgorithm(self, config=None):  # noqa: N802
        self.addParameter(QgsProcessingParameterFile(
            self.INPUT, "Buildings file (index .gpkg, .city.json, .city.jsonl, .usda, .gml, .parquet)",
            fileFilter="arcpro outputs (*.gpkg *.json *.jsonl *.usda *.usdc *.usd *.gml *.parquet)"))
        self.addParameter(QgsProcessingParameterString(self.WHERE, "Filter expression",
                                                       defaultValue="layers >= 2"))
        self.addParameter(QgsProcessingParameterFileDestination(
            self.OUTPUT, "Matching buildings (the input's format)", fileFilter="GeoPackage (*.gpkg)"))

    def processAlgorithm(self, parameters, context, feedback):  # noqa: N802
        src = self.parameterAsFile(parameters, self.INPUT, context)
        where = self.parameterAsString(parameters, self.WHERE, context)
        dst = self.parameterAsFileOutput(parameters, self.OUTPUT, context)
        want = _suffix(src)
        if _suffix(dst) != want:
            fixed = dst[: len(dst) - len(_suffix(dst))] + want if _suffix(dst) else dst + want
            feedback.pushWarning(f"the output has the input's format: writing {fixed}")
            dst = fixed
        self._run(["filter", src, "--where", where, "-o", dst], feedback)
        if want == ".gpkg":
            self._load_index(dst, context, "arcpro buildings (filtered)", self.OUTPUT)
        return {self.OUTPUT: dst}


class ExportRun(_ArcproAlgorithm):
    RUN_DIR, FORMATS, CRS, OUTPUT, INDEX = "RUN_DIR", "FORMATS", "CRS", "OUTPUT", "INDEX"

    def name(self):
        return "export"

    def displayName(self):  # noqa: N802
        return "Export a run"

    def shortHelpString(self):  # noqa: N802
        return ("Runs arcpro export: writes a finished run's buildings (its programs.jsonl; programs are "
                "recompiled, neither the model nor the points are needed) to other city formats. A GeoPackage "
                "index among them is added to the map.")

    def initAlgorithm(self, config=None):  # noqa: N802
        self.addParameter(QgsProcessingParameterFile(self.RUN_DIR, "Run folder (of Reconstruct buildings / arcpro run)",
                                                     behavior=QgsProcessingParameterFile.Folder))
        self.addParameter(QgsProcessingParameterEnum(self.FORMATS, "Formats", options=list(FORMATS),
                                                     allowMultiple=True, defaultValue=[FORMATS.index("gpkg")]))
        self.addParameter(_advanced(QgsProcessingParameterCrs(self.CRS, "CRS to record when the run has none",
                                                              optional=True)))
        self.addParameter(QgsProcessingParameterFolderDestination(self.OUTPUT, "Export folder"))
        self.addOutput(QgsProcessingOutputVectorLayer(self.INDEX, "Buildings (index GeoPackage)"))

    def processAlgorithm(self, parameters, context, feedback):  # noqa: N802
        run_dir = self.parameterAsFile(parameters, self.RUN_DIR, context)
        out = self.parameterAsString(parameters, self.OUTPUT, context)
        formats = [FORMATS[i] for i in self.parameterAsEnums(parameters, self.FORMATS, context)]
        if not formats:
            raise QgsProcessingException("choose at least one format (Formats)")
        args = ["export", run_dir, "--formats", ",".join(formats), "--out", out]
        crs = self.parameterAsCrs(parameters, self.CRS, context)
        if crs.isValid():
            args += ["--crs", crs.authid() or crs.toWkt()]
        result = self._run(args, feedback)
        written = {}  # arcpro export prints "FORMAT PATH" per written output
        for line in result.stdout:
            parts = line.split(None, 1)
            if len(parts) == 2 and parts[0] in FORMATS:
                written[parts[0]] = parts[1].strip()
        index = None
        if written.get("gpkg"):
            index = self._load_index(written["gpkg"], context, "arcpro buildings (export)", self.INDEX)
        return {self.OUTPUT: out, self.INDEX: index}
