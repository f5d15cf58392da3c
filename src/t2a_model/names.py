"""The names a user gives for the models (``Text2Action.load(name)``, the language node's ``model``).

A leaf module (no imports), so that ``t2a_model`` can export the default without loading torch."""

#: the model name that stands for the default (``Text2Action.load()``, the language node's ``model``): the
#: retrieval-augmented GAN where the dataset is found, else the paper's GAN (t2a_model.sample)
DEFAULT_MODEL = "default"
