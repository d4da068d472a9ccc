// (RenderService tests follow once the store lands.)
