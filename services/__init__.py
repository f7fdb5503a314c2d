"""limitrace.services"""
