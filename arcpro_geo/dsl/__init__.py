"""The architectural-program DSL: types, text and JSON forms, checks, tokens and the grammar FSM."""
from .checks import DEFAULT_TOLERANCE, Tolerance, check_contour, check_program
from .errors import ProgramCheckError, ProgramError, ProgramSyntaxError
from .fsm import FSMState, GrammarFSM
from .grammar import FLAT_GRAMMAR, GRAMMAR, GRAMMAR_VERSION, Grammar, paper_grammar
from .jsonform import dumps_json, load_program, loads_json, program_from_json, program_to_json, save_program
from .program import ROOF_TYPES, Layer, Program, Roof, attributes, polygon_area
from .repair import MIN_LAYER_AREA_M2, REPAIR_KINDS, Repair, drop_small_layers, repair_program, repair_program_report, repair_roof
from .text import format_program, parse_program
from .tokens import Normalization, canonicalize, decode, encode, quantize_program

__all__ = [
    "DEFAULT_TOLERANCE", "FLAT_GRAMMAR", "FSMState", "GRAMMAR", "GRAMMAR_VERSION", "Grammar", "GrammarFSM", "Layer", "ROOF_TYPES", "Roof",
    "Normalization", "Program", "ProgramCheckError", "ProgramError", "ProgramSyntaxError", "Tolerance",
    "attributes", "canonicalize", "check_contour", "check_program", "decode", "dumps_json", "encode",
    "format_program", "load_program", "loads_json", "paper_grammar", "parse_program", "polygon_area",
    "program_from_json", "program_to_json", "quantize_program", "repair_program", "repair_program_report", "repair_roof", "save_program", "REPAIR_KINDS", "Repair", "MIN_LAYER_AREA_M2", "drop_small_layers",
]
