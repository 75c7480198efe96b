"""formation.tracker"""
