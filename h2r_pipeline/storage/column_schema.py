"""Dagster column schemas of the stored tables, read from the DataFrame itself."""

import dagster as dg
import pandas as pd


def _column_type(dtype) -> str:
    if pd.api.types.is_bool_dtype(dtype):
        return "bool"
    if pd.api.types.is_integer_dtype(dtype):
        return "int"
    if pd.api.types.is_float_dtype(dtype):
        return "float"
    if pd.api.types.is_datetime64_any_dtype(dtype):
        return "datetime"
    return "string"


def table_schema(df: pd.DataFrame, asset: str | None = None) -> dg.TableSchema:
    """One column per DataFrame column, typed bool/int/float/datetime/string, with its
    description (``column_docs``; ``asset`` picks a table's own meaning of a name)."""
    from h2r_pipeline.storage.column_docs import column_description

    return dg.TableSchema(columns=[
        dg.TableColumn(str(c), _column_type(t), description=column_description(str(c), asset))
        for c, t in df.dtypes.items()])
