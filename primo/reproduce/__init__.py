"""The paper's reproductions, one module per table or figure."""
