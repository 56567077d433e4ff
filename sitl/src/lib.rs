//! The bundled SITL stand-in fleet (SPEC section 4).
