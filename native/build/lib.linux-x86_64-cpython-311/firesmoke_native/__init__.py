"""firesmoke's native core. The public face is `firesmoke_addon.render.marcher`; this
package only holds the compiled module `_core`."""
