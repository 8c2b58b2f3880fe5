"""identification: generalized error model, identification Jacobian, estimation."""

__all__: list[str] = []
