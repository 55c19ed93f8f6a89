"""Systems declared the way a user declares their own (:class:`kkl_fdi.systems.Declaration`), for
``kkl-fdi fit`` and the page "Your own system": ``kkl_fdi.examples.van_der_pol:VDP``."""
