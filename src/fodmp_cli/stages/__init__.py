"""The pipeline stages (collect, train-teacher, distill, eval, export) and ``fodmp run``, which chains them."""
