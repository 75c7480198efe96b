"""formation.supervisor"""
