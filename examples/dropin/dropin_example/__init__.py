"""Drop-in example: HierFedCEA aggregating someone else's model with their own tier map."""
